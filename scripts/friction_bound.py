"""What exact joint-torque data can say about a push's force when the joints stick.

    python scripts/friction_bound.py --robot talos|g1 [--samples 5] [--json OUT]

MuJoCo's ``frictionloss`` is dry friction: a joint at rest holds any friction torque f_i in
[-c_i, c_i], and nothing in the data tells where in that band it sits. With the push's link and
point known (the best case for an estimator) and the feet as known contacts with unknown 6D
wrenches (the jt path), exact data r (the momentum observer's residual with perfect sensors,
viscous friction and offsets known) are

    r = J_push^T F + J_feet^T W + f,      |f_i| <= c_i on the band's rows, f = 0 elsewhere,

with F (3,) the push force at its point [N] and W (12,) the feet's wrenches about the world
origin [N, N m]. Every F for which some W and some f in the band reproduce r is consistent with
the data: the set

    S(r) = {F : exists W, f in the band with J_push^T F + J_feet^T W + f = r}

is a convex polytope (the projection onto F of a polytope in (F, W, f)). Its support function
h(u) = max {u^T F : F in S(r)} is one linear program; the polytope itself (its vertices) comes
from refining the convex hull of support points until no facet normal finds a point beyond its
facet. From the vertices: the range of |F| / |F_true|, the worst relative error
max ||F - F_true|| / |F_true| over S(r), and the error of the set's Chebyshev centre.

Two facts make the numbers a statement about every estimator (module ``minimax_radius``): with
the band symmetric, D = {J-consistent changes of F made by a friction change g in [-c, c]} is a
centrally symmetric set; the data cannot tell f_true = g from f_true = -g (2 g is absorbed), so
for any estimator one of the two has an error of at least R0 = max ||dF|| over D (the "minimax
radius"); and any estimate inside S(r) errs by at most diam S(r) <= 2 R0.

The pushes are section 7's (``scenes.evaluation.sensors``): TALOS's eight pushes of section 6,
G1's three, with section 7's friction (Coulomb 0.5 N m, viscous 0.1 N m s/rad on every joint),
at ``--samples`` ticks of each push from 20 ms after its onset (the scorer's settle time) to its
end. The band (``CROSS.md`` contract 2): a joint is at rest when |qd| < v_s (the calibration's
smoothing velocity, 0.02 rad/s) and its friction is then an unknown in [-c, c]; a sliding joint
has the model's friction -c sign(qd). MuJoCo's frictionloss is a soft constraint whose force is
in [-c, c] at every velocity but reaches -c sign(qd) only when sliding fast, so the script
reports both: "all": every joint in the band (exactly true of the simulation), and "rest": the
band on the joints at rest and the model on the others (the true F can then fall outside S).
"distal": the feet's wrenches measured (the ankle F/T sensors), every joint in the band.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog, minimize
from scipy.spatial import ConvexHull, QhullError

V_S = 0.02  # [rad/s] the calibration's smoothing velocity: |qd| below it is "at rest"
WARM, ON, SETTLE = 1.0, 0.4, 0.02  # [s] section 7's push start, duration; the scorer's settle
MAX_LPS = 4000  # support programs per set before the hull refinement gives up (not converged)


# ---------------------------------------------------------------------------------- the set
@dataclass(frozen=True, kw_only=True)
class ForceSet:
    """The data's equations r = A F + B W + E f with f in [lo, hi] (F (3,), W free).

    Attributes:
        A: (n, 3) push rows, J_push^T [m or 1].
        B: (n, k) known-contact rows, J_feet^T (k may be 0).
        E: (n, m) band rows: columns of the identity at the band's joints.
        r: (n,) the data [N, N m].
        lo, hi: (m,) the band [N m].
    """

    A: np.ndarray
    B: np.ndarray
    E: np.ndarray
    r: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    def support(self, u: np.ndarray):
        """max u^T F over the set: (value, F (3,), W (k,), f (m,)); None if unbounded;
        raises ``Infeasible`` when no F reproduces the data."""
        k, m = self.B.shape[1], self.E.shape[1]
        cost = np.concatenate((-np.asarray(u, dtype=float), np.zeros(k + m)))
        a_eq = np.hstack((self.A, self.B, self.E))
        bounds = [(None, None)] * (3 + k) + list(zip(self.lo, self.hi, strict=True))
        res = linprog(cost, A_eq=a_eq, b_eq=self.r, bounds=bounds, method="highs")
        if res.status == 3:
            return None
        if res.status == 2:
            raise Infeasible("no force and band friction reproduce the data")
        if res.status != 0:
            raise RuntimeError(f"linprog failed: {res.message}")
        x = res.x
        return float(-res.fun), x[:3], x[3 : 3 + k], x[3 + k :]

    def least_squares(self, f: np.ndarray | None = None) -> np.ndarray:
        """F of the least-squares solution of A F + B W = r - E f (f default 0): the estimate
        of an estimator that takes the band's friction as f."""
        rhs = self.r - (0.0 if f is None else self.E @ f)
        x = np.linalg.lstsq(np.hstack((self.A, self.B)), rhs, rcond=None)[0]
        return x[:3]


class Infeasible(ValueError):
    """The data are outside the model: no F and band friction reproduce them."""


@dataclass(frozen=True, kw_only=True)
class Polytope:
    """The set's vertices (p, 3) [N]; ``converged`` False if the refinement hit ``MAX_LPS``;
    ``dim`` the affine dimension (0: one point; 3: a solid)."""

    vertices: np.ndarray
    converged: bool
    dim: int
    lps: int

    def max_distance(self, x: np.ndarray) -> float:
        """max ||F - x|| over the set (a convex function: its max is at a vertex)."""
        return float(np.max(np.linalg.norm(self.vertices - x, axis=1)))

    def min_norm(self) -> float:
        """min ||F|| over the set: the distance from 0 to the convex hull of the vertices."""
        v = self.vertices
        if len(v) == 1:
            return float(np.linalg.norm(v[0]))
        # minimise ||v^T w|| over the simplex of vertex weights w (a small convex QP)
        p = len(v)
        gram = v @ v.T
        res = minimize(
            lambda w: w @ gram @ w,
            np.full(p, 1.0 / p),
            jac=lambda w: 2.0 * gram @ w,
            bounds=[(0.0, 1.0)] * p,
            constraints=({"type": "eq", "fun": lambda w: w.sum() - 1.0},),
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 500},
        )
        return float(np.sqrt(max(res.fun, 0.0)))

    def chebyshev_centre(self) -> np.ndarray:
        """The centre of the largest ball inside the set (the vertex mean if it is flat)."""
        if self.dim < 3:
            return self.vertices.mean(axis=0)
        hull = ConvexHull(self.vertices)
        normals, offsets = hull.equations[:, :3], hull.equations[:, 3]  # n.x + b <= 0, |n| = 1
        cost = np.array([0.0, 0.0, 0.0, -1.0])  # maximise the radius
        a_ub = np.hstack((normals, np.ones((len(normals), 1))))
        res = linprog(cost, A_ub=a_ub, b_ub=-offsets, bounds=[(None, None)] * 4, method="highs")
        if res.status != 0:
            raise RuntimeError(f"Chebyshev centre: {res.message}")
        return res.x[:3]


def _affine_dim(points: np.ndarray, tol: float) -> int:
    if len(points) < 2:
        return 0
    s = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    return int(np.sum(s > tol))


def polytope(fs: ForceSet, scale: float) -> Polytope | None:
    """The set's vertices by hull refinement (None if the set is unbounded: F not
    identifiable). ``scale`` [N] sets the tolerance (1e-7 of it)."""
    tol = 1e-7 * max(scale, 1.0)
    points: list[np.ndarray] = []
    lps = 0

    def probe(u) -> np.ndarray | None:
        nonlocal lps
        lps += 1
        out = fs.support(u)
        return None if out is None else out[1]

    for u in np.vstack((np.eye(3), -np.eye(3))):
        p = probe(u)
        if p is None:
            return None
        points.append(p)
    pts = np.array(points)
    dim = _affine_dim(pts, 10 * tol)
    if dim < 3:  # a point, a segment or a flat polygon: probe the cube's 26 directions too
        dirs = np.array(
            [
                (a, b, c)
                for a in (-1, 0, 1)
                for b in (-1, 0, 1)
                for c in (-1, 0, 1)
                if (a, b, c) != (0, 0, 0)
            ],
            dtype=float,
        )
        extra = [probe(u / np.linalg.norm(u)) for u in dirs]
        pts = np.vstack((pts, np.array(extra)))
        dim = _affine_dim(pts, 10 * tol)
        if dim < 3:
            return Polytope(vertices=_unique(pts, tol), converged=dim == 0, dim=dim, lps=lps)
    checked: list[np.ndarray] = []
    converged = False
    while lps < MAX_LPS:
        try:
            hull = ConvexHull(pts)
        except QhullError:
            hull = ConvexHull(pts, qhull_options="QJ")
        new = []
        for eq in hull.equations:
            n, b = eq[:3], eq[3]
            if any(float(n @ c) > 1.0 - 1e-12 for c in checked):
                continue  # a facet normal already shown to support the set
            p = probe(n)
            if float(n @ p) > -b + tol:
                new.append(p)
            else:
                checked.append(n)
        if not new:
            converged = True
            break
        pts = np.vstack((pts, np.array(new)))
    hull = ConvexHull(pts)
    return Polytope(vertices=pts[hull.vertices], converged=converged, dim=3, lps=lps)


def _unique(pts: np.ndarray, tol: float) -> np.ndarray:
    out: list[np.ndarray] = []
    for p in pts:
        if all(np.linalg.norm(p - q) > tol for q in out):
            out.append(p)
    return np.array(out)


def minimax_radius(fs: ForceSet, f_true_band: np.ndarray, scale: float) -> float | None:
    """R0: max ||dF|| over the changes of F the data cannot see (the symmetric set D).

    D = S(r0) - F_true for the data r0 = A F_true + B W_true (the realised friction taken out),
    with the band [-c, c] symmetric. Any estimator errs by at least R0 for one of two friction
    vectors in the band that give the same data; an estimate inside S(r) errs by at most 2 R0.
    ``f_true_band`` is the realised friction on the band's rows, removed from ``fs.r``.
    """
    half = 0.5 * (fs.hi - fs.lo)
    centred = ForceSet(A=fs.A, B=fs.B, E=fs.E, r=fs.r - fs.E @ f_true_band, lo=-half, hi=half)
    poly = polytope(centred, scale)
    if poly is None:
        return None
    x0 = centred.least_squares()
    return poly.max_distance(x0)


# ------------------------------------------------------------------------------ the pushes
@dataclass(frozen=True, kw_only=True)
class PushSample:
    """One tick of a push in MuJoCo (Pinocchio conventions).

    Attributes:
        q: (nq,) configuration; v: (nv,) local velocity.
        link: the pushed link; point_world: (3,) push point [m]; force_world: (3,) force [N].
        tau_ext: (nv,) true external generalized force (pushes and floor, no friction).
        friction: (nj,) realised dry-friction torque of every joint (MuJoCo frictionloss) [N m].
        coulomb: (nj,) the joints' Coulomb friction c [N m].
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    link: str
    point_world: np.ndarray
    force_world: np.ndarray
    tau_ext: np.ndarray
    friction: np.ndarray
    coulomb: np.ndarray


def section7_pushes(robot: str) -> list[tuple[str, tuple, float, int]]:
    """(link, approach direction, magnitude [N], seed) of section 7's pushes of ``robot``."""
    from scenes.evaluation import sensors
    from scenes.evaluation.experiments import PUSHES_8

    if robot == "talos":
        return [(link, d, mag, 60 + i) for i, (link, d, mag) in enumerate(PUSHES_8)]
    if robot == "g1":
        return [(link, d, mag, 80 + i) for i, (link, d, mag) in enumerate(sensors.G1_PUSHES)]
    raise SystemExit(f"unknown robot {robot!r}; valid choices: talos, g1")


def run_push(robot: str, push, samples: int) -> list[PushSample]:
    """Simulate one of section 7's pushes as section 7 builds it (robot, seed, friction; the
    noise does not change the physics) and return ``samples`` ticks of it."""
    import mujoco

    from scenes.evaluation import sensors
    from scenes.pushes import Push
    from scenes.simulation import SimConfig, Simulation

    link, direction, magnitude, seed = push
    layout = "paper" if robot == "talos" else "none"
    friction = sensors.sim_friction()
    sim = Simulation(
        SimConfig(
            robot=robot,
            sensors=layout,
            seed=seed,
            noise=sensors.sim_noise(robot, seed=seed),
            friction=friction,
        )
    )
    names = sim.robot.joint_names
    coulomb = np.array([friction.per_joint(names)[n][0] for n in names])
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    while sim.time < WARM - 1e-9:
        sim.step()
    point = sim.surface_point(link, d)
    sim.add_push(
        Push(
            link=link,
            point_world=tuple(point),
            force_world=tuple(magnitude * d),
            start=WARM,
            duration=ON,
            name="push",
        )
    )
    times = WARM + SETTLE + (ON - SETTLE) * (np.arange(samples) + 0.5) / samples
    dry = int(mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF)
    out = []
    for t_sample in times:
        while sim.time < t_sample - 1e-9:
            sim.step()
        sim.step()  # the tick at t_sample: its measurement, truth and constraint forces
        m = sim.measurement(noise=False)
        data = sim.data
        rows = np.flatnonzero(data.efc_type[: data.nefc] == dry)
        f_mj = np.zeros(sim.model.nv)
        np.add.at(f_mj, data.efc_id[rows], data.efc_force[rows])
        (applied,) = [p for p in sim.applied_pushes() if p[3] == "push"]
        out.append(
            PushSample(
                t=float(m.t),
                q=m.q,
                v=m.v,
                link=link,
                point_world=np.array(applied[1]),
                force_world=np.array(applied[2]),
                tau_ext=sim.true_tau_ext().copy(),
                friction=f_mj[sim.built.dadr],
                coulomb=coulomb,
            )
        )
    return out


def jacobians(robot_model, sample: PushSample, feet) -> tuple[np.ndarray, np.ndarray]:
    """(A (nv, 3), B (nv, 6 len(feet))): the push point's and the feet's generalized-force
    maps, J_point^T and J_foot^T (feet wrenches about the world origin, world axes)."""
    import pinocchio as pin

    model = robot_model.model
    data = model.createData()
    pin.computeJointJacobians(model, data, sample.q)
    world = pin.ReferenceFrame.WORLD

    def spatial(link):
        return pin.getJointJacobian(model, data, robot_model.link_joint_id(link), world)

    j = spatial(sample.link)
    p = sample.point_world
    skew = np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])
    j_point = j[:3] - skew @ j[3:]  # velocity of the point: v_O + w x p
    b = np.vstack([spatial(f) for f in feet]).T
    return j_point.T, b


@dataclass(frozen=True, kw_only=True)
class Figures:
    """One sample's figures for one variant (relative to |F_true|; None: not defined)."""

    norm_min: float | None
    norm_max: float | None
    worst: float | None
    centre: float | None
    zero_friction: float | None
    minimax: float | None
    inside: bool | None  # F_true in S(r) (False possible in "rest")
    converged: bool


def analyse(fs: ForceSet, f_band_true: np.ndarray, f_zero: np.ndarray, F_true) -> Figures:
    """The figures of one set: ``f_band_true`` the realised friction on the band's rows,
    ``f_zero`` what the 'friction = 0' estimator assumes there (zeros)."""
    scale = float(np.linalg.norm(F_true))
    ls = fs.least_squares(f_zero)
    zero_err = float(np.linalg.norm(ls - F_true)) / scale
    try:
        poly = polytope(fs, scale)
    except Infeasible:
        return Figures(
            norm_min=None,
            norm_max=None,
            worst=None,
            centre=None,
            zero_friction=zero_err,
            minimax=None,
            inside=False,
            converged=True,
        )
    if poly is None:
        return Figures(
            norm_min=0.0,
            norm_max=math.inf,
            worst=math.inf,
            centre=None,
            zero_friction=zero_err,
            minimax=math.inf,
            inside=True,
            converged=True,
        )
    inside = _contains(fs, F_true, scale)
    r0 = minimax_radius(fs, f_band_true, scale)
    return Figures(
        norm_min=poly.min_norm() / scale,
        norm_max=float(np.max(np.linalg.norm(poly.vertices, axis=1))) / scale,
        worst=poly.max_distance(F_true) / scale,
        centre=float(np.linalg.norm(poly.chebyshev_centre() - F_true)) / scale,
        zero_friction=zero_err,
        minimax=None if r0 is None else r0 / scale,
        inside=inside,
        converged=poly.converged,
    )


def _contains(fs: ForceSet, F: np.ndarray, scale: float) -> bool:
    """Whether some W and band friction (the band widened by 1e-9 |F|) reproduce the data
    with this F."""
    k, m = fs.B.shape[1], fs.E.shape[1]
    slack = 1e-9 * scale
    res = linprog(
        np.zeros(k + m),
        A_eq=np.hstack((fs.B, fs.E)),
        b_eq=fs.r - fs.A @ F,
        bounds=[(None, None)] * k + list(zip(fs.lo - slack, fs.hi + slack, strict=True)),
        method="highs",
    )
    return res.status == 0


VARIANTS = ("all", "rest", "rest_known", "distal")


def sample_sets(sample: PushSample, A, B) -> dict:
    """variant -> (ForceSet, realised friction on the band's rows)."""
    nv = len(sample.tau_ext)
    c = sample.coulomb
    f_pin = np.concatenate((np.zeros(6), sample.friction))
    r = sample.tau_ext + f_pin  # the observer's residual with exact data
    joint_rows = np.arange(6, nv)
    rest = np.abs(sample.v[6:]) < V_S
    out = {}
    e_all = np.eye(nv)[:, joint_rows]
    out["all"] = (ForceSet(A=A, B=B, E=e_all, r=r, lo=-c, hi=c), sample.friction)
    model = np.where(rest, 0.0, -c * np.sign(sample.v[6:]))  # sliding: -c sign(qd)
    r_rest = r - np.concatenate((np.zeros(6), model))
    e_rest = np.eye(nv)[:, joint_rows[rest]]
    out["rest"] = (
        ForceSet(A=A, B=B, E=e_rest, r=r_rest, lo=-c[rest], hi=c[rest]),
        sample.friction[rest],
    )
    sliding = np.concatenate((np.zeros(6), np.where(rest, 0.0, sample.friction)))
    out["rest_known"] = (
        ForceSet(A=A, B=B, E=e_rest, r=r - sliding, lo=-c[rest], hi=c[rest]),
        sample.friction[rest],
    )
    w_true = np.linalg.lstsq(B, sample.tau_ext - A @ sample.force_world, rcond=None)[0]
    no_feet = np.zeros((nv, 0))
    out["distal"] = (
        ForceSet(A=A, B=no_feet, E=e_all, r=r - B @ w_true, lo=-c, hi=c),
        sample.friction,
    )
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", required=True, choices=("talos", "g1"))
    ap.add_argument("--samples", type=int, default=5, help="ticks per push (default 5)")
    ap.add_argument("--pushes", type=str, default="", help="comma-separated push indices")
    ap.add_argument("--json", type=str, default="", help="write the per-sample figures here")
    args = ap.parse_args(argv)
    from estimator import load_robot
    from scenes.evaluation import sensors

    feet = sensors.TALOS_FEET if args.robot == "talos" else sensors.G1_FEET
    model = load_robot(args.robot, sensors="none")
    pushes = section7_pushes(args.robot)
    chosen = [int(x) for x in args.pushes.split(",")] if args.pushes else range(len(pushes))
    rows = []
    for i in chosen:
        push = pushes[i]
        for s in run_push(args.robot, push, args.samples):
            A, B = jacobians(model, s, feet)
            check = np.linalg.lstsq(B, s.tau_ext - A @ s.force_world, rcond=None)
            resid = float(np.linalg.norm(B @ check[0] - (s.tau_ext - A @ s.force_world)))
            leg = np.array([_on_leg(n) for n in model.joint_names])
            saturated = np.abs(s.friction) > 0.99 * s.coulomb
            row = {
                "push": i,
                "link": push[0],
                "t": s.t,
                "force_n": float(np.linalg.norm(s.force_world)),
                "truth_residual": resid,
                "rest_joints": int(np.sum(np.abs(s.v[6:]) < V_S)),
                "leg_saturated": float(np.mean(saturated[leg])),
                "other_saturated": float(np.mean(saturated[~leg])),
            }
            for name, (fs, f_band) in sample_sets(s, A, B).items():
                fig = analyse(fs, f_band, np.zeros(fs.E.shape[1]), s.force_world)
                row[name] = fig.__dict__
            rows.append(row)
            print(_row_line(row), file=sys.stderr, flush=True)
    print(table(args.robot, rows, pushes))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1, default=float)
    return 0


def _on_leg(name: str) -> bool:
    return any(k in name for k in ("leg_", "hip", "knee", "ankle"))


def _row_line(row) -> str:
    a = row["all"]
    return (
        f"push {row['push']} t={row['t']:.3f} truth resid {row['truth_residual']:.1e} "
        f"all: worst {_pct(a['worst'])} minimax {_pct(a['minimax'])} "
        f"centre {_pct(a['centre'])} zero {_pct(a['zero_friction'])}"
    )


def _pct(x) -> str:
    if x is None:
        return "-"
    if not math.isfinite(x):
        return "unbounded"
    return f"{100 * x:.1f} %"


def _median(rows, variant, key):
    vals = [r[variant][key] for r in rows if r[variant][key] is not None]
    return float(np.median(vals)) if vals else None


def table(robot: str, rows, pushes) -> str:
    """The per-push medians over the samples (markdown)."""
    lines = [
        f"## {robot}: push force consistent with exact data, static friction band "
        f"(medians over {len(rows) // max(1, len({r['push'] for r in rows}))} ticks)",
        "",
        "| push | |F| [N] | variant | |F| range / |F_true| | worst error | minimax R0 | "
        "Chebyshev centre error | f = 0 error | F_true inside |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for i in sorted({r["push"] for r in rows}):
        sub = [r for r in rows if r["push"] == i]
        for v in VARIANTS:
            lo, hi = _median(sub, v, "norm_min"), _median(sub, v, "norm_max")
            rng = "-" if lo is None else f"{lo:.3f} - {hi:.3f}"
            inside = sum(bool(r[v]["inside"]) for r in sub)
            lines.append(
                f"| {i} {pushes[i][0]} | {sub[0]['force_n']:.0f} | {v} | {rng} | "
                f"{_pct(_median(sub, v, 'worst'))} | {_pct(_median(sub, v, 'minimax'))} | "
                f"{_pct(_median(sub, v, 'centre'))} | {_pct(_median(sub, v, 'zero_friction'))} "
                f"| {inside}/{len(sub)} |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
