"""What exact joint-torque data can say about a push's force when the joints stick.

    python scripts/friction_bound.py --robot talos|g1 [--samples 8] [--pushes 0,2]
        [--estimator] [--json OUT]          (or --load OUT: print the tables of a saved run)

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
facet (``polytope``). From the vertices, relative to |F_true|: the range of |F|, the worst
error max ||F - F_true|| over S, the radius of the smallest ball holding S (no estimator can
guarantee less on these data; the ball's centre guarantees it) and the centre's error.

Over the whole band (``minimax_radius``): for data without friction and the band's
half-widths, D = S - F_true is centrally symmetric; friction mid + g and mid - g give the same
data for the pushes F_true + d and F_true - d, so every estimator errs by at least
R0 = max ||d|| over D for one of them; any realised S has a diameter of at most 2 R0.

The pushes are section 7's (``scenes.evaluation.sensors``): TALOS's eight pushes of section 6,
G1's three, with section 7's friction (Coulomb 0.5 N m, viscous 0.1 N m s/rad on every joint),
at ``--samples`` ticks of each push from 20 ms after its onset (the scorer's settle time) to its
end. The band (``CROSS.md`` contract 2): a joint is at rest when |qd| < v_s (the calibration's
smoothing velocity, 0.02 rad/s) and its friction is then an unknown in [-c, c]; a sliding joint
has the model's friction -c sign(qd). MuJoCo's frictionloss is a soft constraint whose force is
in [-c, c] at every velocity but reaches -c sign(qd) only when sliding fast, so the script
reports five variants (``sample_sets``): "all": every joint in the band (exactly true of the
simulation); "rest": contract 2 (the true F can then fall outside S); "signed": the band at
rest and a one-sided band -sign(qd) [0, c] when sliding; "stuck": the band only on the joints
whose realised friction is not saturated, the others' +-c known (an oracle that knows which
joints stick); "distal": the feet's wrenches measured (the ankle F/T sensors), every joint in
the band. ``--estimator`` also runs the shipped estimator with the true friction as its
calibration on the same pushes (exact data, and realistic noise). Findings:
docs/evaluation/sensors/BOUND.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.optimize import linprog, minimize
from scipy.spatial import ConvexHull, QhullError

V_S = 0.02  # [rad/s] the calibration's smoothing velocity: |qd| below it is "at rest"
WARM, ON, SETTLE = 1.0, 0.4, 0.02  # [s] section 7's push start, duration; the scorer's settle
MAX_LPS = 2000  # support programs per set before the hull refinement gives up (not converged)


# ---------------------------------------------------------------------------------- the set
@dataclass(frozen=True, kw_only=True)
class ForceSet:
    """The data's equations r = A F + B W + E f with f in [lo, hi] (F (p,), W free).

    Attributes:
        A: (n, p) push rows, J_push^T [m or 1]: p = 3 for a force at a known point, 6 for a
            wrench (force, moment about the point) on the link.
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
        """max u^T F over the set: (value, F (p,), W (k,), f (m,)); None if unbounded;
        raises ``Infeasible`` when no F reproduces the data."""
        p, k = self.A.shape[1], self.B.shape[1]
        cost = np.concatenate((-np.asarray(u, dtype=float), np.zeros(k + self.E.shape[1])))
        a_eq, b_eq = self.equations
        bounds = [(None, None)] * (p + k) + list(zip(self.lo, self.hi, strict=True))
        res = linprog(cost, A_eq=a_eq, b_eq=b_eq, bounds=bounds, method="highs")
        if res.status == 3:
            return None
        if res.status == 2:
            raise Infeasible("no force and band friction reproduce the data")
        if res.status != 0:
            raise RuntimeError(f"linprog failed: {res.message}")
        x = res.x
        return float(-res.fun), x[:p], x[p : p + k], x[p + k :]

    @cached_property
    def equations(self) -> tuple[np.ndarray, np.ndarray]:
        """The equations [A B E] x = r as independent, orthonormal rows (U^T [A B E],
        U^T r with U spanning the range of [A B E]); the rows of a rank-deficient system
        confuse the LP solver's presolve (it reported exact, consistent data infeasible).
        Raises ``Infeasible`` if r is outside that range by more than 1e-9 of its norm."""
        return _independent_rows(np.hstack((self.A, self.B, self.E)), self.r)

    def least_squares(self, f: np.ndarray | None = None) -> np.ndarray:
        """F of the least-squares solution of A F + B W = r - E f (f default 0): the estimate
        of an estimator that takes the band's friction as f."""
        rhs = self.r - (0.0 if f is None else self.E @ f)
        x = np.linalg.lstsq(np.hstack((self.A, self.B)), rhs, rcond=None)[0]
        return x[: self.A.shape[1]]


def _independent_rows(M: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    U, sv, _ = np.linalg.svd(M, full_matrices=False)
    U = U[:, sv > 1e-10 * sv[0]]
    outside = r - U @ (U.T @ r)
    if np.linalg.norm(outside) > 1e-9 * max(1.0, float(np.linalg.norm(r))):
        raise Infeasible("the data are outside the range of the model's equations")
    return U.T @ M, U.T @ r


class Infeasible(ValueError):
    """The data are outside the model: no F and band friction reproduce them."""


@dataclass(frozen=True, kw_only=True)
class Polytope:
    """The set: its vertices (p, 3) [N], in the affine subspace origin + basis y (dim
    ``dim``: 0 one point, 1 a segment, 2 a polygon, 3 a solid); ``converged`` False if the
    refinement stopped at ``MAX_LPS`` support programs (the hull then lies inside the set)."""

    vertices: np.ndarray
    origin: np.ndarray
    basis: np.ndarray
    converged: bool
    lps: int

    @property
    def dim(self) -> int:
        return self.basis.shape[1]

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

    def enclosing_ball(self) -> tuple[np.ndarray, float]:
        """(centre (3,), radius): the smallest ball holding the set. Its centre is the
        estimate with the least worst-case error over every friction in the band that fits
        these data; the radius is that worst case (no estimator guarantees less)."""
        v = self.vertices
        if len(v) == 1:
            return v[0], 0.0
        if self.dim == 1:
            return 0.5 * (v[0] + v[1]), 0.5 * float(np.linalg.norm(v[1] - v[0]))
        x0 = v.mean(axis=0)
        t0 = float(np.max(np.sum((v - x0) ** 2, axis=1)))
        res = minimize(
            lambda z: z[3],
            np.r_[x0, t0],
            jac=lambda z: np.r_[0.0, 0.0, 0.0, 1.0],
            constraints=(
                {
                    "type": "ineq",
                    "fun": lambda z: z[3] - np.sum((v - z[:3]) ** 2, axis=1),
                    "jac": lambda z: np.hstack((2.0 * (v - z[:3]), np.ones((len(v), 1)))),
                },
            ),
            method="SLSQP",
            options={"ftol": 1e-14, "maxiter": 500},
        )
        centre = res.x[:3]
        return centre, self.max_distance(centre)

    def chebyshev_centre(self) -> np.ndarray:
        """The centre of the largest ball inside the set, within its affine subspace."""
        if self.dim == 0:
            return self.vertices[0]
        y = (self.vertices - self.origin) @ self.basis
        if self.dim == 1:
            return self.origin + self.basis[:, 0] * 0.5 * (y.min() + y.max())
        normals, offsets = _hull_equations(y)  # n.y + b <= 0, |n| = 1
        d = self.dim
        cost = np.zeros(d + 1)
        cost[-1] = -1.0  # maximise the radius
        a_ub = np.hstack((normals, np.ones((len(normals), 1))))
        res = linprog(cost, A_ub=a_ub, b_ub=-offsets, bounds=[(None, None)] * (d + 1))
        if res.status != 0:
            raise RuntimeError(f"Chebyshev centre: {res.message}")
        return self.origin + self.basis @ res.x[:d]


def _hull_equations(y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(normals (k, d), offsets (k,)) of the convex hull of points y (p, d), d = 1, 2 or 3:
    n.y + b <= 0 inside, |n| = 1."""
    if y.shape[1] == 1:
        return np.array([[1.0], [-1.0]]), np.array([-y.max(), y.min()])
    try:
        hull = ConvexHull(y)
    except QhullError:
        hull = ConvexHull(y, qhull_options="QJ")
    return hull.equations[:, :-1], hull.equations[:, -1]


def _subspace(points: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(origin (3,), basis (3, d)): the affine hull of the points, directions in which they
    spread by more than tol."""
    origin = points.mean(axis=0)
    if len(points) < 2:
        return origin, np.zeros((3, 0))
    _, s, vt = np.linalg.svd(points - origin, full_matrices=False)
    return origin, vt[s > tol].T


_CUBE = np.array(
    [
        (a, b, c)
        for a in (-1.0, 0.0, 1.0)
        for b in (-1.0, 0.0, 1.0)
        for c in (-1.0, 0.0, 1.0)
        if (a, b, c) != (0.0, 0.0, 0.0)
    ]
)


def polytope(fs: ForceSet, scale: float) -> Polytope | None:
    """The set's vertices by hull refinement (None if the set is unbounded: F not
    identifiable).

    Start from the support points in the 26 directions of a cube's faces, edges and corners;
    then, in the affine subspace the points span, probe the outer normal of every facet of
    their convex hull and add the support point when it lies beyond the facet by more than
    tol = max(1e-7 ``scale`` [N], 1e-4 of the points' largest axis extent) (LP solutions
    are exact to about 1e-9 only); stop when no facet moves. The result is the set to tol.
    """
    lps = 0

    def probe(u) -> np.ndarray | None:
        nonlocal lps
        lps += 1
        out = fs.support(u)
        return None if out is None else out[1]

    points = []
    for u in _CUBE / np.linalg.norm(_CUBE, axis=1, keepdims=True):
        p = probe(u)
        if p is None:
            return None
        points.append(p)
    pts = np.array(points)
    tol = max(1e-7 * max(scale, 1.0), 1e-4 * float(np.max(np.ptp(pts, axis=0))))
    converged = False
    checked: list[np.ndarray] = []
    while True:
        origin, basis = _subspace(pts, 10 * tol)
        if basis.shape[1] == 0:
            converged = True
            break
        if lps >= MAX_LPS:
            break
        y = (pts - origin) @ basis
        normals, offsets = _hull_equations(y)
        new = []
        for n_sub, b in zip(normals, offsets, strict=True):
            u = basis @ n_sub  # unit: the basis is orthonormal
            if any(float(u @ c) > 1.0 - 1e-12 for c in checked):
                continue  # a normal already shown to support the set
            p = probe(u)
            if float(u @ p) > float(u @ origin) - b + tol:
                new.append(p)
            else:
                checked.append(u)
        if not new:
            converged = True
            break
        pts = np.vstack((pts, np.array(new)))
    origin, basis = _subspace(pts, 10 * tol)
    if basis.shape[1] == 0:
        vertices = pts[:1]
    else:
        y = (pts - origin) @ basis
        if basis.shape[1] == 1:
            vertices = pts[[int(np.argmin(y)), int(np.argmax(y))]]
        else:
            try:
                hull = ConvexHull(y)
            except QhullError:
                hull = ConvexHull(y, qhull_options="QJ")
            vertices = pts[hull.vertices]
    return Polytope(vertices=vertices, origin=origin, basis=basis, converged=converged, lps=lps)


def minimax_radius(fs: ForceSet, r_clean: np.ndarray, scale: float) -> float | None:
    """R0: max ||dF|| over the changes of F the data cannot see (the symmetric set D).

    D = S - F_true for the data ``r_clean`` = A F_true + B W_true (no friction: the band's
    friction at the band's centre) with the band's half-widths h = (hi - lo) / 2 around it.
    The frictions mid + g and mid - g (|g| <= h) are both in the band and give the same data
    when A dF + B dW = 2 g: any estimator errs by at least R0 for one of them; an estimate
    inside S(r) errs by at most 2 R0 (the sections of a centrally symmetric body). Returns
    inf if F is not identifiable, None if ``r_clean`` does not fit the model's equations.
    """
    half = 0.5 * (fs.hi - fs.lo)
    centred = ForceSet(A=fs.A, B=fs.B, E=fs.E, r=r_clean, lo=-half, hi=half)
    try:
        poly = polytope(centred, scale)
    except Infeasible:  # r_clean outside the model: not data without friction
        return None
    if poly is None:
        return math.inf
    x0 = centred.least_squares()
    return poly.max_distance(x0)


def line_offset(fs6: ForceSet, F_true: np.ndarray, directions: int = 16) -> float | None:
    """How far from the true point the data may put the push's line of action [m].

    ``fs6`` is the set of link wrenches (F, m), m the moment about the true point; a pure
    force through a point p has m = (p - p_true) x F, so its line of action passes at
    |m_perp| / |F| from p_true. Returns max u^T m over ``directions`` unit u perpendicular to
    F_true (a polygon inside the circle: within cos(pi / directions) of the maximum of
    |m_perp|) divided by |F_true|; None if the moment is not determined (unbounded).
    """
    f_hat = F_true / np.linalg.norm(F_true)
    e1 = np.cross(f_hat, [1.0, 0.0, 0.0] if abs(f_hat[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(f_hat, e1)
    best = 0.0
    for theta in 2 * np.pi * np.arange(directions) / directions:
        u = np.r_[0.0, 0.0, 0.0, np.cos(theta) * e1 + np.sin(theta) * e2]
        out = fs6.support(u)
        if out is None:
            return None
        best = max(best, out[0])
    return best / float(np.linalg.norm(F_true))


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
        stuck: (nj,) the joint's friction is inside the band, not saturated at +-c (MuJoCo's
            joint sticks; a saturated one slides or creeps, often below v_s).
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
    stuck: np.ndarray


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
                stuck=np.abs(f_mj[sim.built.dadr]) < (1.0 - 1e-6) * coulomb,
            )
        )
    return out


def jacobians(robot_model, sample: PushSample, feet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A (nv, 3), B (nv, 6 len(feet)), A6 (nv, 6)): the push point's and the feet's
    generalized-force maps, J_point^T and J_foot^T (feet wrenches about the world origin,
    world axes), and the pushed link's for a wrench (force, moment about the push point)."""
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
    return j_point.T, b, np.hstack((j_point.T, j[3:].T))


@dataclass(frozen=True, kw_only=True)
class Figures:
    """One sample's figures for one variant (relative to |F_true|; None: not defined)."""

    norm_min: float | None
    norm_max: float | None
    worst: float | None
    centre: float | None  # the Chebyshev centre's error (not unique in a long set)
    radius: float | None  # the smallest ball holding S(r)
    ball_centre: float | None  # that ball's centre's error
    mid_friction: float | None
    minimax: float | None
    inside: bool | None  # F_true in S(r) (False possible in "rest")
    converged: bool
    lps: int = 0  # support programs of the hull refinement


def analyse(fs: ForceSet, r_clean: np.ndarray, f_zero: np.ndarray, F_true) -> Figures:
    """The figures of one set: ``r_clean`` its data without friction (``minimax_radius``),
    ``f_zero`` what the point estimate assumes on the band's rows (the band's middle: 0 for a
    symmetric band), its error is ``mid_friction``."""
    scale = float(np.linalg.norm(F_true))
    ls = fs.least_squares(f_zero)
    mid_err = float(np.linalg.norm(ls - F_true)) / scale
    try:
        poly = polytope(fs, scale)
    except Infeasible:  # the band's model is wrong here; R0 is what it would guarantee if right
        r0 = minimax_radius(fs, r_clean, scale)
        return Figures(
            norm_min=None,
            norm_max=None,
            worst=None,
            centre=None,
            radius=None,
            ball_centre=None,
            mid_friction=mid_err,
            minimax=None if r0 is None else r0 / scale,
            inside=False,
            converged=True,
        )
    if poly is None:
        return Figures(
            norm_min=0.0,
            norm_max=math.inf,
            worst=math.inf,
            centre=None,
            radius=math.inf,
            ball_centre=None,
            mid_friction=mid_err,
            minimax=math.inf,
            inside=True,
            converged=True,
        )
    inside = _contains(fs, F_true, scale)
    r0 = minimax_radius(fs, r_clean, scale)
    ball, radius = poly.enclosing_ball()
    return Figures(
        norm_min=poly.min_norm() / scale,
        norm_max=float(np.max(np.linalg.norm(poly.vertices, axis=1))) / scale,
        worst=poly.max_distance(F_true) / scale,
        centre=float(np.linalg.norm(poly.chebyshev_centre() - F_true)) / scale,
        radius=radius / scale,
        ball_centre=float(np.linalg.norm(ball - F_true)) / scale,
        mid_friction=mid_err,
        minimax=None if r0 is None else r0 / scale,
        inside=inside,
        converged=poly.converged,
        lps=poly.lps,
    )


def _contains(fs: ForceSet, F: np.ndarray, scale: float) -> bool:
    """Whether some W and band friction (the band widened by 1e-6 N m) reproduce the data
    with this F."""
    k, m = fs.B.shape[1], fs.E.shape[1]
    slack = max(1e-6, 1e-9 * scale)  # above the LP solver's feasibility tolerance
    try:
        a_eq, b_eq = _independent_rows(np.hstack((fs.B, fs.E)), fs.r - fs.A @ F)
    except Infeasible:
        return False
    res = linprog(
        np.zeros(k + m),
        A_eq=a_eq,
        b_eq=b_eq,
        bounds=[(None, None)] * k + list(zip(fs.lo - slack, fs.hi + slack, strict=True)),
        method="highs",
    )
    return res.status == 0


VARIANTS = ("all", "stuck", "rest", "signed", "distal")


def sample_sets(sample: PushSample, A, B) -> dict:
    """variant -> (ForceSet, its data without friction). Variants (module docstring): "all"
    every joint in the band; "stuck" the band on the joints whose friction is not saturated,
    the saturated ones' friction (+-c) known (an oracle of stick and slip); "rest" contract 2
    (the band on |qd| < v_s, -c sign(qd) on the others); "signed" the band on the joints at
    rest and a one-sided band -sign(qd) [0, c] on the sliding ones; "distal" the feet's
    wrenches measured, every joint in the band."""
    nv = len(sample.tau_ext)
    c, qd = sample.coulomb, sample.v[6:]
    r = sample.tau_ext + np.concatenate((np.zeros(6), sample.friction))  # exact residual
    joint_rows = np.arange(6, nv)
    clean = sample.tau_ext  # A F + B W: the data without friction

    def band(mask, known_friction, lo=None, hi=None):
        """The band on ``mask``'s joints, the others' friction taken as ``known_friction``
        (nj,) and removed from the data."""
        known = np.concatenate((np.zeros(6), np.where(mask, 0.0, known_friction)))
        E = np.eye(nv)[:, joint_rows[mask]]
        lo = -c[mask] if lo is None else lo
        hi = c[mask] if hi is None else hi
        return ForceSet(A=A, B=B, E=E, r=r - known, lo=lo, hi=hi), clean

    every = np.ones(len(c), dtype=bool)
    rest = np.abs(qd) < V_S
    out = {
        "all": band(every, sample.friction),
        "stuck": band(sample.stuck, sample.friction),
        "rest": band(rest, -c * np.sign(qd)),
        # one-sided: a sliding joint's friction opposes its motion, magnitude up to c
        "signed": band(
            every,
            sample.friction,
            lo=np.where(rest | (qd > 0), -c, 0.0),
            hi=np.where(rest | (qd < 0), c, 0.0),
        ),
    }
    w_true = np.linalg.lstsq(B, sample.tau_ext - A @ sample.force_world, rcond=None)[0]
    feet = B @ w_true
    out["distal"] = (
        ForceSet(A=A, B=np.zeros((nv, 0)), E=np.eye(nv)[:, joint_rows], r=r - feet, lo=-c, hi=c),
        clean - feet,
    )
    return out


def model_estimate_error(sample: PushSample, A, B, v_s: float = V_S) -> float:
    """Relative error of the least-squares F when every joint's friction is taken as the
    estimator's smooth model -c tanh(qd / v_s) (``estimator.friction``; the true c, exact
    velocities), on exact data: what the friction model alone costs."""
    model = np.concatenate((np.zeros(6), -sample.coulomb * np.tanh(sample.v[6:] / v_s)))
    r = sample.tau_ext + np.concatenate((np.zeros(6), sample.friction)) - model
    x = np.linalg.lstsq(np.hstack((A, B)), r, rcond=None)[0]
    return float(np.linalg.norm(x[:3] - sample.force_world) / np.linalg.norm(sample.force_world))


def offsets(fs: ForceSet, A6: np.ndarray, r_clean: np.ndarray, F_true) -> dict:
    """The line-of-action offsets [m] with the push point unknown on the link: on the
    realised data ("offset_worst") and on the centred band ("offset_minimax", the worst over
    the band that no estimator can rule out); None where the data do not fit the model, inf
    where the moment is not determined."""
    half = 0.5 * (fs.hi - fs.lo)
    realised = ForceSet(A=A6, B=fs.B, E=fs.E, r=fs.r, lo=fs.lo, hi=fs.hi)
    centred = ForceSet(A=A6, B=fs.B, E=fs.E, r=r_clean, lo=-half, hi=half)
    out = {}
    for key, fs6 in (("offset_worst", realised), ("offset_minimax", centred)):
        try:
            d = line_offset(fs6, F_true)
        except Infeasible:
            d = None
            out[key] = None
            continue
        out[key] = math.inf if d is None else d
    return out


def estimator_runs(robot: str, chosen) -> list[dict]:
    """The shipped estimator (jt path, section 7's 'after' settings) with the TRUE friction as
    its calibration, on each chosen push: once on exact data (the simulation's friction only,
    no noise, no offsets) and once with section 7's realistic noise (no offsets). Per push and
    condition: the scorer's median force and position errors. Shows how much of the error is
    the data's limit (the tables above) and how much the estimator's."""
    from dataclasses import replace

    from estimator import load_robot
    from estimator.friction import Calibration
    from scenes.bridge import NoiseConfig
    from scenes.evaluation import sensors
    from scenes.evaluation.dynamic import PushSpec, RunSpec, run

    names = load_robot(robot, sensors="none").joint_names
    friction = sensors.sim_friction().per_joint(names)
    truth = Calibration(
        joint_names=names,
        coulomb=[friction[n][0] for n in names],
        viscous=[friction[n][1] for n in names],
        joint_offset=np.zeros(len(names)),
        robot=robot,
    )
    feet = sensors.TALOS_FEET if robot == "talos" else sensors.G1_FEET
    common = {**sensors.NOISY_SENSORS, "known_contacts": feet, "method": "jt"}
    variants = (("true_calibration", {**common, "calibration": truth, **sensors.AFTER_ISOLATION}),)
    out = []
    pushes = section7_pushes(robot)
    for i in chosen:
        link, direction, magnitude, seed = pushes[i]
        for condition, noise in (
            ("exact", NoiseConfig()),
            ("noise", NoiseConfig.realistic(seed=seed)),
        ):
            spec = RunSpec(
                robot=robot,
                layout="paper" if robot == "talos" else "none",
                seed=seed,
                duration=WARM + ON + 0.2,
                pushes=(
                    PushSpec(
                        link=link, direction=direction, magnitude=magnitude, start=WARM, duration=ON
                    ),
                ),
                variants=variants,
                warmup=WARM,
                sim_noise=replace(noise, seed=seed),
                sim_friction=sensors.sim_friction(),
            )
            ev = run(spec)["variants"]["true_calibration"]["events"][0]
            out.append(
                {
                    "push": i,
                    "link": link,
                    "condition": condition,
                    "force_error": ev["force_error_median"],
                    "position_error_m": ev["position_error_median_m"],
                    "wrong_link": ev["wrong_link_rate"],
                }
            )
            print(out[-1], file=sys.stderr, flush=True)
    return out


def estimator_table(robot: str, runs) -> str:
    lines = [
        f"## {robot}: the estimator (jt, 'after', the true friction as calibration)",
        "",
        "| push | exact data: force / position / wrong link | realistic noise: force / position "
        "/ wrong link |",
        "|---|---|---|",
    ]
    for i in sorted({r["push"] for r in runs}):
        cells = []
        for cond in ("exact", "noise"):
            (r,) = [x for x in runs if x["push"] == i and x["condition"] == cond]
            pos = "-" if r["position_error_m"] is None else f"{100 * r['position_error_m']:.1f} cm"
            wrong = "-" if r["wrong_link"] is None else f"{100 * r['wrong_link']:.0f} %"
            cells.append(f"{_pct(r['force_error'])} / {pos} / {wrong}")
        lines.append(f"| {i} {_link(runs, i)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _link(runs, i) -> str:
    return next(r["link"] for r in runs if r["push"] == i)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--robot", required=True, choices=("talos", "g1"))
    ap.add_argument("--samples", type=int, default=5, help="ticks per push (default 5)")
    ap.add_argument("--pushes", type=str, default="", help="comma-separated push indices")
    ap.add_argument("--json", type=str, default="", help="write the per-sample figures here")
    ap.add_argument("--load", type=str, default="", help="print the table of a --json file")
    ap.add_argument(
        "--estimator",
        action="store_true",
        help="also run the shipped estimator with the true friction (exact data, noise)",
    )
    args = ap.parse_args(argv)
    if args.samples < 1:
        ap.error(f"--samples must be at least 1, got {args.samples}")
    if args.load:
        try:
            with open(args.load) as fh:
                saved = json.load(fh)
        except (OSError, json.JSONDecodeError) as exc:
            ap.error(f"--load {args.load}: {exc}")
        if not isinstance(saved, dict) or "samples" not in saved or "estimator" not in saved:
            ap.error(
                f"--load {args.load}: not a --json file of this script (keys samples, estimator)"
            )
        print(table(args.robot, saved["samples"], section7_pushes(args.robot)))
        if saved["estimator"]:
            print()
            print(estimator_table(args.robot, saved["estimator"]))
        return 0
    from estimator import load_robot
    from scenes.evaluation import sensors

    feet = sensors.TALOS_FEET if args.robot == "talos" else sensors.G1_FEET
    model = load_robot(args.robot, sensors="none")
    pushes = section7_pushes(args.robot)
    chosen = range(len(pushes))
    if args.pushes:
        try:
            chosen = [int(x) for x in args.pushes.split(",")]
        except ValueError:
            ap.error(f"--pushes: comma-separated integers, got {args.pushes!r}")
        bad = [i for i in chosen if not 0 <= i < len(pushes)]
        if bad:
            ap.error(f"--pushes: {bad} out of range; {args.robot} has pushes 0..{len(pushes) - 1}")
    rows = []
    for i in chosen:
        push = pushes[i]
        for s in run_push(args.robot, push, args.samples):
            A, B, A6 = jacobians(model, s, feet)
            check = np.linalg.lstsq(B, s.tau_ext - A @ s.force_world, rcond=None)
            resid = float(np.linalg.norm(B @ check[0] - (s.tau_ext - A @ s.force_world)))
            leg = np.array([_on_leg(n) for n in model.joint_names])
            saturated = ~s.stuck
            qd = s.v[6:]
            rest = np.abs(qd) < V_S
            sliding = ~rest
            row = {
                "push": i,
                "link": push[0],
                "t": s.t,
                "force_n": float(np.linalg.norm(s.force_world)),
                "truth_residual": resid,
                "rest_joints": int(np.sum(rest)),
                "stuck_joints": int(np.sum(s.stuck)),
                "leg_stuck": int(np.sum(s.stuck[leg])),
                "leg_rest": int(np.sum(rest[leg])),
                "rest_agrees_stuck": float(np.mean(rest == s.stuck)),
                # sliding by velocity, yet MuJoCo's friction not at -c sign(qd)
                "sliding_off_model": int(
                    np.sum(sliding & (np.abs(s.friction + s.coulomb * np.sign(qd)) > 0.01))
                ),
                "sliding_aiding_motion": int(np.sum(sliding & (s.friction * qd > 0))),
                "joints": len(qd),
                "saturated_fraction": float(np.mean(saturated)),
                "model_error": model_estimate_error(s, A, B),
            }
            for name, (fs, r_clean) in sample_sets(s, A, B).items():
                fig = analyse(fs, r_clean, 0.5 * (fs.lo + fs.hi), s.force_world)
                row[name] = dict(fig.__dict__, **offsets(fs, A6, r_clean, s.force_world))
            rows.append(row)
            print(_row_line(row), file=sys.stderr, flush=True)
    print(table(args.robot, rows, pushes))
    runs = []
    if args.estimator:
        runs = estimator_runs(args.robot, chosen)
        print()
        print(estimator_table(args.robot, runs))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"samples": rows, "estimator": runs}, fh, indent=1, default=float)
    return 0


def _on_leg(name: str) -> bool:
    return any(k in name for k in ("leg_", "hip", "knee", "ankle"))


def _row_line(row) -> str:
    a = row["all"]
    return (
        f"push {row['push']} t={row['t']:.3f} truth resid {row['truth_residual']:.1e} "
        f"all: worst {_pct(a['worst'])} minimax {_pct(a['minimax'])} "
        f"ball centre {_pct(a['ball_centre'])} zero {_pct(a['mid_friction'])}"
    )


def _pct(x) -> str:
    if x is None:
        return "-"
    if not math.isfinite(x):
        return "unbounded"
    return f"{100 * x:.1f} %"


def _cm(x) -> str:
    if x is None:
        return "-"
    if not math.isfinite(x):
        return "unbounded"
    return f"{100 * x:.1f}"


def _median(rows, variant, key):
    vals = [r[variant][key] for r in rows if r[variant][key] is not None]
    return float(np.median(vals)) if vals else None


def table(robot: str, rows, pushes) -> str:
    """The per-push medians over the samples and the pooled medians (markdown)."""
    legs = {"leg_left_3_link", "leg_right_4_link"}
    lines = [
        f"## {robot}: push force consistent with exact data, static friction band "
        f"(medians over {len(rows) // max(1, len({r['push'] for r in rows}))} ticks)",
        "",
        "| push | ‖F‖ [N] | variant | ‖F‖ / ‖F_true‖ | worst | radius | ball centre | "
        "f = mid | minimax R0 | F_true in S | line offset worst / minimax [cm] |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    keys = ("worst", "radius", "ball_centre", "mid_friction", "minimax")
    for i in sorted({r["push"] for r in rows}):
        sub = [r for r in rows if r["push"] == i]
        for v in VARIANTS:
            lo, hi = _median(sub, v, "norm_min"), _median(sub, v, "norm_max")
            rng = "-" if lo is None else f"{lo:.3f} - {hi:.3f}"
            inside = sum(bool(r[v]["inside"]) for r in sub)
            cells = " | ".join(_pct(_median(sub, v, k)) for k in keys)
            off = " / ".join(_cm(_median(sub, v, k)) for k in ("offset_worst", "offset_minimax"))
            lines.append(
                f"| {i} {pushes[i][0]} | {sub[0]['force_n']:.0f} | {v} | {rng} | {cells} "
                f"| {inside}/{len(sub)} | {off} |"
            )
    lines += [
        "",
        "Pooled medians over every tick (the targets are pooled medians):",
        "",
        "| pushes | variant | worst | radius | ball centre | f = mid | minimax R0 |",
        "|---|---|---|---|---|---|---|",
    ]
    groups = [("all", rows)]
    if any(r["link"] in legs for r in rows):
        groups.append(("without thigh and shin", [r for r in rows if r["link"] not in legs]))
    for label, sub in groups:
        for v in VARIANTS:
            cells = " | ".join(_pct(_median(sub, v, k)) for k in keys)
            lines.append(f"| {label} | {v} | {cells} |")
    lines += [
        "",
        "Joints at rest and stuck (medians over the ticks; of "
        f"{rows[0]['joints']} joints, 12 on the legs):",
        "",
        "| push | at rest (abs(qd) < v_s) | legs at rest | stuck (abs(f) < c) | legs stuck | "
        "rest = stuck | sliding, friction off -c sign(qd) | sliding, friction along qd | "
        "smooth-model estimate error |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for i in sorted({r["push"] for r in rows}):
        sub = [r for r in rows if r["push"] == i]

        def med(key, sub=sub):
            return float(np.median([r[key] for r in sub]))

        lines.append(
            f"| {i} {pushes[i][0]} | {med('rest_joints'):.0f} | {med('leg_rest'):.0f} | "
            f"{med('stuck_joints'):.0f} | {med('leg_stuck'):.0f} | "
            f"{100 * med('rest_agrees_stuck'):.0f} % | {med('sliding_off_model'):.0f} | "
            f"{med('sliding_aiding_motion'):.0f} | {_pct(med('model_error'))} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
