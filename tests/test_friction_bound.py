"""scripts/friction_bound.py: the set of push forces that exact data allow under a friction band,
checked against independent computations on small synthetic systems (no MuJoCo)."""

from __future__ import annotations

import importlib.util
import itertools
import sys
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[1] / "scripts" / "friction_bound.py"
_SPEC = importlib.util.spec_from_file_location("friction_bound", _PATH)
fb = importlib.util.module_from_spec(_SPEC)
sys.modules["friction_bound"] = fb
_SPEC.loader.exec_module(fb)


def _system(rng, n: int, k: int, m: int, c: float):
    """A random r = A F + B W + E f with f in [-c, c] on m of the n rows (not the first 6)."""
    A = rng.standard_normal((n, 3))
    B = rng.standard_normal((n, k))
    rows = rng.choice(np.arange(6, n), size=m, replace=False)
    E = np.eye(n)[:, np.sort(rows)]
    F = rng.uniform(-20, 20, size=3) + np.array([40.0, 0.0, 0.0])
    W = rng.standard_normal(k) * 10
    f = rng.uniform(-c, c, size=m)
    return A, B, E, F, W, f


def test_support_of_a_square_system_is_the_closed_form_and_a_box_vertex():
    # [A B] square and invertible: F = F0 - G f is affine in f, so max u^T F over the box is
    # u^T F0 + sum_i c |(G^T u)_i|, reached with f_i = -c sign((G^T u)_i): a vertex of the box
    rng = np.random.default_rng(0)
    A, B, E, F, W, f = _system(rng, n=9, k=6, m=3, c=0.5)
    r = A @ F + B @ W + E @ f
    fs = fb.ForceSet(A=A, B=B, E=E, r=r, lo=np.full(3, -0.5), hi=np.full(3, 0.5))
    M_inv = np.linalg.inv(np.hstack((A, B)))
    F0, G = (M_inv @ r)[:3], (M_inv @ E)[:3]
    vertices = [np.array(s) * 0.5 for s in itertools.product((-1, 1), repeat=3)]
    for u in rng.standard_normal((20, 3)):
        value, F_opt, _, f_opt = fs.support(u)
        closed = u @ F0 + 0.5 * np.sum(np.abs(G.T @ u))
        brute = max(u @ (F0 - G @ v) for v in vertices)
        assert value == pytest.approx(closed, rel=1e-9, abs=1e-9)
        assert value == pytest.approx(brute, rel=1e-9, abs=1e-9)
        assert np.allclose(np.abs(f_opt), 0.5, atol=1e-9)  # the optimum sits on a box vertex
        assert u @ F_opt == pytest.approx(value, rel=1e-9, abs=1e-9)


def test_without_friction_the_set_collapses_to_the_true_force():
    rng = np.random.default_rng(1)
    A, B, E, F, W, _ = _system(rng, n=16, k=8, m=10, c=0.0)
    r = A @ F + B @ W
    fs = fb.ForceSet(A=A, B=B, E=E, r=r, lo=np.zeros(10), hi=np.zeros(10))
    poly = fb.polytope(fs, scale=np.linalg.norm(F))
    assert poly.dim == 0
    assert np.allclose(poly.vertices, F, atol=1e-6)
    # with c > 0 the same system gives a solid set around F
    fs_c = fb.ForceSet(A=A, B=B, E=E, r=r, lo=np.full(10, -0.5), hi=np.full(10, 0.5))
    poly_c = fb.polytope(fs_c, scale=np.linalg.norm(F))
    assert poly_c.dim == 3 and poly_c.converged
    assert poly_c.max_distance(F) > 1e-3


def test_unidentifiable_force_gives_no_polytope():
    # a push whose rows are a combination of the known contacts' rows: F is not determined
    rng = np.random.default_rng(2)
    A, B, E, F, W, f = _system(rng, n=16, k=8, m=10, c=0.5)
    A[:, 0] = B @ rng.standard_normal(8)
    fs = fb.ForceSet(
        A=A, B=B, E=E, r=A @ F + B @ W + E @ f, lo=-np.full(10, 0.5), hi=np.full(10, 0.5)
    )
    assert fb.polytope(fs, scale=50.0) is None


def _feasible_frictions(fs, rng, count):
    """The F of friction vectors in the band that reproduce the data with some F and W: a
    rejection sample of f = f_0 + Z y, Z spanning the frictions the data do not see (the null
    space of N^T E, N the left null space of [A B]), f_0 an interior point of the band's
    consistent frictions."""
    M = np.hstack((fs.A, fs.B))
    U, s, _ = np.linalg.svd(M)
    N = U[:, np.sum(s > 1e-10) :]  # N^T (r - E f) = 0 for every consistent f
    C, d = N.T @ fs.E, N.T @ fs.r
    _, sc, vt = np.linalg.svd(C)
    Z = vt[np.sum(sc > 1e-10) :].T
    corners = [fs.support(u)[3] for u in np.vstack((np.eye(3), -np.eye(3)))]
    f_0 = np.mean(corners, axis=0)
    pinv = np.linalg.pinv(M)
    out, tries = [], 0
    while len(out) < count and tries < 200_000:
        tries += 1
        f = f_0 + Z @ rng.uniform(-1, 1, size=Z.shape[1]) * 0.5
        if np.all(f >= fs.lo) and np.all(f <= fs.hi):
            assert np.allclose(C @ f, d, atol=1e-8)
            out.append((pinv @ (fs.r - fs.E @ f))[:3])
    assert len(out) == count
    return np.array(out)


def test_sampled_frictions_in_the_band_never_leave_the_set_and_lps_match_the_hull():
    rng = np.random.default_rng(3)
    A, B, E, F, W, f = _system(rng, n=16, k=8, m=10, c=0.5)
    fs = fb.ForceSet(
        A=A, B=B, E=E, r=A @ F + B @ W + E @ f, lo=np.full(10, -0.5), hi=np.full(10, 0.5)
    )
    poly = fb.polytope(fs, scale=np.linalg.norm(F))
    assert poly is not None and poly.converged and poly.dim == 3
    from scipy.spatial import ConvexHull

    hull = ConvexHull(poly.vertices)
    samples = _feasible_frictions(fs, rng, 300)
    slack = hull.equations[:, :3] @ samples.T + hull.equations[:, 3:4]
    assert slack.max() < 1e-6  # every consistent F is inside the computed set
    assert np.max(hull.equations[:, :3] @ F + hull.equations[:, 3]) < 1e-6  # the truth too
    for u in rng.standard_normal((30, 3)):  # the hull is the exact projection
        value = fs.support(u)[0]
        assert value == pytest.approx(np.max(poly.vertices @ u), rel=1e-7, abs=1e-7)
    # brute force: the set's extent along an axis covers every sampled F and no more
    for axis in range(3):
        e = np.eye(3)[axis]
        assert samples[:, axis].max() <= fs.support(e)[0] + 1e-9
        assert samples[:, axis].min() >= -fs.support(-e)[0] - 1e-9


def test_minimax_radius_is_attained_by_two_frictions_the_data_cannot_tell_apart():
    rng = np.random.default_rng(4)
    A, B, E, F, W, _ = _system(rng, n=16, k=8, m=10, c=0.5)
    lo, hi = np.full(10, -0.5), np.full(10, 0.5)
    clean = A @ F + B @ W
    centred = fb.ForceSet(A=A, B=B, E=E, r=clean, lo=lo, hi=hi)
    scale = np.linalg.norm(F)
    r0 = fb.minimax_radius(centred, clean, scale)
    poly = fb.polytope(centred, scale)
    assert r0 == pytest.approx(poly.max_distance(F), rel=1e-9)
    # the far point's friction f* and -f* are both in the band and give the same data for the
    # pushes F + d and F - d, d = F* - F: whatever an estimator answers, one error is >= |d|
    far = max(poly.vertices, key=lambda v: np.linalg.norm(v - F))
    u = (far - F) / np.linalg.norm(far - F)
    _, F_star, W_star, f_star = centred.support(u)
    d, dW = F_star - F, W_star - W
    assert np.all(np.abs(f_star) <= 0.5 + 1e-9)
    data_a = A @ (F + d) + B @ (W + dW) + E @ f_star
    data_b = A @ (F - d) + B @ (W - dW) - E @ f_star
    assert np.allclose(data_a, data_b, atol=1e-8)
    assert np.linalg.norm(d) >= r0 * (1 - 1e-6)
    for _ in range(3):  # any realised friction: its set's diameter is at most 2 R0
        g = rng.uniform(-0.5, 0.5, size=10)
        fs = fb.ForceSet(A=A, B=B, E=E, r=clean + E @ g, lo=lo, hi=hi)
        v = fb.polytope(fs, scale).vertices
        diam = max(np.linalg.norm(a - b) for a in v for b in v)
        assert diam <= 2 * r0 + 1e-9
        fig = fb.analyse(fs, clean, np.zeros(10), F)
        assert fig.inside and fig.worst <= 2 * fig.minimax + 1e-9
        assert fig.radius <= fig.worst + 1e-9  # the ball about the truth holds the set


@pytest.mark.parametrize("m", [1, 2])
def test_flat_sets_are_the_images_of_the_box_vertices(m):
    # a square system with one or two band rows: the set is F0 - G f over the box, a segment
    # or a parallelogram, whose vertices are the images of the box's vertices
    rng = np.random.default_rng(5 + m)
    A, B, E, F, W, f = _system(rng, n=9, k=6, m=m, c=0.5)
    r = A @ F + B @ W + E @ f
    fs = fb.ForceSet(A=A, B=B, E=E, r=r, lo=np.full(m, -0.5), hi=np.full(m, 0.5))
    M_inv = np.linalg.inv(np.hstack((A, B)))
    F0, G = (M_inv @ r)[:3], (M_inv @ E)[:3]
    corners = np.array([F0 - G @ (0.5 * np.array(s)) for s in itertools.product((-1, 1), repeat=m)])
    poly = fb.polytope(fs, scale=np.linalg.norm(F))
    assert poly.dim == m and poly.converged
    assert len(poly.vertices) == len(corners)
    for c in corners:
        assert np.min(np.linalg.norm(poly.vertices - c, axis=1)) < 1e-6
    centre, radius = poly.enclosing_ball()
    assert np.allclose(centre, F0, atol=1e-5)  # the box is symmetric about f = 0
    assert radius == pytest.approx(np.max(np.linalg.norm(corners - F0, axis=1)), rel=1e-6)
    # the largest inscribed ball's centre (not unique in a long parallelogram) is inside
    y = (poly.chebyshev_centre() - poly.origin) @ poly.basis
    normals, offsets = fb._hull_equations((poly.vertices - poly.origin) @ poly.basis)
    assert np.all(normals @ y + offsets < 1e-9)


class _SampleHumanoid:
    """Pinocchio's sample humanoid (free flyer, two 6-joint legs) as the script's robot:
    links are named by their joints."""

    def __init__(self):
        import pinocchio as pin

        self.model = pin.buildSampleModelHumanoid(True)
        self.joint_names = tuple(self.model.names[j] for j in range(2, self.model.njoints))

    def link_joint_id(self, link: str) -> int:
        return self.model.getJointId(link)


FEET = ("rleg_wrist2_joint", "lleg_wrist2_joint")


def _pushed_sample(robot, rng, link, coulomb):
    """A tick of a push at a random point of ``link`` with random feet wrenches and a friction
    in the band: tau_ext = J_p^T F + J_feet^T W (exact by construction)."""
    import pinocchio as pin

    nj = len(robot.joint_names)
    q = pin.neutral(robot.model)
    q[7:] = rng.uniform(-0.6, 0.6, size=nj)
    sample = fb.PushSample(
        t=0.0,
        q=q,
        v=np.r_[np.zeros(6), rng.uniform(-0.05, 0.05, size=nj)],
        link=link,
        point_world=rng.uniform(-0.3, 0.3, size=3),
        force_world=np.array([40.0, -10.0, 5.0]),
        tau_ext=np.zeros(robot.model.nv),
        friction=np.zeros(nj),
        coulomb=np.full(nj, coulomb),
        stuck=np.ones(nj, dtype=bool),
    )
    A, B, A6 = fb.jacobians(robot, sample, FEET)
    W = rng.standard_normal(12) * 20
    friction = rng.uniform(-coulomb, coulomb, size=nj)
    from dataclasses import replace

    return replace(sample, tau_ext=A @ sample.force_world + B @ W, friction=friction), A, B, A6


def test_jacobians_map_wrenches_like_rnea_with_external_forces():
    # J^T of the script against Pinocchio's RNEA: tau(q, 0, 0) - tau(q, 0, 0, f_ext) = J^T f
    import pinocchio as pin

    robot = _SampleHumanoid()
    rng = np.random.default_rng(7)
    sample, A, B, A6 = _pushed_sample(robot, rng, "larm_elbow_joint", 0.5)
    model, data = robot.model, robot.model.createData()
    zero = np.zeros(model.nv)
    free = pin.rnea(model, data, sample.q, zero, zero).copy()

    def generalized(wrenches_world):  # joint id -> (6,) wrench about the world origin
        fext = pin.StdVec_Force()
        for _ in range(model.njoints):
            fext.append(pin.Force.Zero())
        pin.forwardKinematics(model, data, sample.q)
        for j, w in wrenches_world.items():
            fext[j] = data.oMi[j].actInv(pin.Force(w))
        return free - pin.rnea(model, data, sample.q, zero, zero, fext)

    F, p, m = sample.force_world, sample.point_world, np.array([0.3, -0.2, 0.1])
    j = robot.link_joint_id(sample.link)
    assert np.allclose(A @ F, generalized({j: np.r_[F, np.cross(p, F)]}), atol=1e-9)
    assert np.allclose(A6 @ np.r_[F, m], generalized({j: np.r_[F, np.cross(p, F) + m]}), atol=1e-9)
    W = rng.standard_normal(12)
    feet = {robot.link_joint_id(f): W[6 * i : 6 * i + 6] for i, f in enumerate(FEET)}
    assert np.allclose(B @ W, generalized(feet), atol=1e-9)


def test_humanoid_push_is_exact_without_friction_and_with_the_feet_measured():
    robot = _SampleHumanoid()
    rng = np.random.default_rng(8)
    # no friction: every variant's set is the true force
    sample, A, B, _ = _pushed_sample(robot, rng, "larm_elbow_joint", 0.0)
    for name, (fs, clean) in fb.sample_sets(sample, A, B).items():
        fig = fb.analyse(fs, clean, 0.5 * (fs.lo + fs.hi), sample.force_world)
        assert fig.radius < 1e-6 and fig.worst < 1e-6 and fig.inside, name
    # friction 0.5 N m in the band: the set grows on the jt path and holds the truth, but the
    # six base rows (no friction) fix F once the feet's wrenches are known
    sample, A, B, _ = _pushed_sample(robot, rng, "larm_elbow_joint", 0.5)
    sets = fb.sample_sets(sample, A, B)
    fs, clean = sets["all"]
    fig = fb.analyse(fs, clean, np.zeros(fs.E.shape[1]), sample.force_world)
    assert fig.inside and fig.minimax > 1e-3 and fig.radius <= fig.worst + 1e-9
    fs, clean = sets["distal"]
    fig = fb.analyse(fs, clean, np.zeros(fs.E.shape[1]), sample.force_world)
    assert fig.inside and fig.worst < 1e-6 and fig.minimax < 1e-6
