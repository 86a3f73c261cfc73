"""Static friction as a bounded unknown (estimator.stiction, EstimatorConfig.stiction_band)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from estimator import Estimator, EstimatorConfig, Measurement, load_robot
from estimator.errors import EstimatorError
from estimator.friction import Calibration
from estimator.isolation.identification import force_map
from estimator.sampling import SurfaceSampler
from estimator.stiction import PRIOR, band_loss, band_lstsq, dead_zone, rest_band
from estimator.synth import static_standing


def _random_problem(seed: int, m: int = 24, n: int = 6):
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((m, n))
    r = a @ rng.standard_normal(n) + rng.uniform(-1.5, 1.5, m)
    band = np.where(rng.random(m) < 0.6, rng.uniform(0.2, 1.0, m), 0.0)
    sigma = rng.uniform(0.1, 0.5, m)
    return a, r, band, sigma


def test_dead_zone_and_rest_band_follow_their_definitions():
    e = np.array([-2.0, -0.5, 0.0, 0.3, 1.5])
    np.testing.assert_allclose(dead_zone(e, np.full(5, 0.5)), [-1.5, 0.0, 0.0, 0.0, 1.0])
    # contract: a joint is at rest when |qd| < v_s; then its band is its Coulomb term
    c = np.array([0.5, 0.4, 0.3, 0.2])
    qd = np.array([0.0, -0.019, 0.02, 0.5])
    np.testing.assert_array_equal(rest_band(c, qd, 0.02), [0.5, 0.4, 0.0, 0.0])


@pytest.mark.parametrize("seed", range(6))
def test_band_lstsq_finds_the_minimum_an_independent_solver_finds(seed):
    from scipy.optimize import minimize

    a, r, band, sigma = _random_problem(seed)
    fit = band_lstsq(a, r, band, sigma)

    def loss(w):
        return band_loss(r - a @ w, band, sigma)

    def grad(w):
        e = r - a @ w
        g = dead_zone(e, band) / sigma**2 + PRIOR * e / (sigma**2 + band**2 / 3.0)
        return -2.0 * a.T @ g

    ref = minimize(loss, np.zeros(a.shape[1]), jac=grad, method="BFGS", options={"gtol": 1e-12})
    assert fit.loss == pytest.approx(loss(fit.w), rel=1e-12)
    assert fit.loss <= ref.fun * (1 + 1e-9) + 1e-12
    # the centring prior makes the minimiser unique: both solvers find the same w
    np.testing.assert_allclose(fit.w, ref.x, atol=1e-6 * (1 + np.abs(ref.x).max()))
    # and the band did something: some rows inside, some outside their bands
    inside = (band > 0) & (np.abs(fit.resid) <= band)
    assert inside.any() and fit.outside.any()
    assert fit.chi2 == pytest.approx(float(np.sum((dead_zone(fit.resid, band) / sigma) ** 2)))


def test_without_a_band_it_is_weighted_least_squares():
    a, r, _, sigma = _random_problem(11)
    fit = band_lstsq(a, r, np.zeros_like(r), sigma)
    w_ref = np.linalg.lstsq(a / sigma[:, None], r / sigma, rcond=None)[0]
    np.testing.assert_allclose(fit.w, w_ref, rtol=1e-9, atol=1e-12)
    assert fit.iterations <= 2


@pytest.fixture(scope="module")
def talos_arm_push():
    """TALOS standing, a 50 N push on the upper arm: the stacked problem r = A w of the feet
    (6D wrenches) and the push (a force at its point), and the exact w."""
    robot = load_robot("talos", sensors="none")
    q0 = robot.standing_configuration()
    sampler = SurfaceSampler(robot)
    sampler.set_configuration(q0)
    push = sampler.sample(np.random.default_rng(1), links={"arm_left_3_link"}, force_range=(50, 50))
    q, _, feet_wrenches, _ = static_standing(robot, q0, contacts=[push])
    model, data = robot.model, robot.model.createData()
    pin.computeJointJacobians(model, data, q)

    def jac_t(joint):
        return pin.getJointJacobian(model, data, joint, pin.ReferenceFrame.WORLD).T

    feet = [robot.link_joint_id(link) for link, _ in robot.end_effectors[:2]]
    point = np.asarray(push.point_world)
    a = np.concatenate([jac_t(j) for j in feet] + [jac_t(push.joint_id) @ force_map(point)], axis=1)
    w = np.concatenate([feet_wrenches.reshape(-1), np.asarray(push.force_world)])
    return robot, a, w


def test_exact_data_without_friction_are_recovered_exactly(talos_arm_push):
    robot, a, w = talos_arm_push
    band = np.r_[np.zeros(6), np.full(robot.nj, 0.5)]
    sigma = np.r_[np.full(6, 0.25), np.full(robot.nj, 0.0625)]
    fit = band_lstsq(a, a @ w, band, sigma)
    np.testing.assert_allclose(fit.w, w, rtol=1e-9, atol=1e-7)
    assert fit.chi2 < 1e-18


def test_friction_within_the_band_costs_the_push_no_more_than_least_squares(talos_arm_push):
    """Friction torques drawn uniformly in [-c, c] on every joint row (a robot at rest): the
    band-aware fit recovers the push force at least as well as plain least squares."""
    robot, a, w = talos_arm_push
    c = 0.5
    band = np.r_[np.zeros(6), np.full(robot.nj, c)]
    sigma = np.r_[np.full(6, 0.25), np.full(robot.nj, 0.0625)]
    f_true = w[-3:]
    err_ls, err_band = [], []
    for k in range(40):
        rng = np.random.default_rng(100 + k)
        r = a @ w + band * rng.uniform(-1.0, 1.0, robot.nv)
        w_ls = np.linalg.lstsq(a, r, rcond=None)[0]
        fit = band_lstsq(a, r, band, sigma)
        err_ls.append(np.linalg.norm(w_ls[-3:] - f_true))
        err_band.append(np.linalg.norm(fit.w[-3:] - f_true))
        # the truth lies within the bands, so the fit leaves no misfit beyond them (up to
        # the centring prior's pull, far below one unit of noise)
        assert fit.chi2 < 1e-2
    err_ls, err_band = np.array(err_ls), np.array(err_band)
    assert np.median(err_band) <= np.median(err_ls)
    assert np.count_nonzero(err_band <= err_ls) >= 20


def test_stiction_band_is_checked():
    robot = load_robot("g1", sensors="none")
    with pytest.raises(EstimatorError, match="stiction_band needs a calibration"):
        Estimator(robot, EstimatorConfig(stiction_band=True))
    with pytest.raises(EstimatorError, match="stiction_band"):
        Estimator(robot, EstimatorConfig(stiction_band=1, calibration=Calibration.zeros(robot)))


def test_g1_pelvis_push_with_hip_friction_is_never_isolated_on_another_body():
    """G1 standing, a 40 N push on the pelvis, every joint's friction a constant torque within
    its band (the hips' included), a little noise: the contact is found on the pelvis or
    reported as a guess or ambiguous, never isolated on a hip link (a silent failure)."""
    robot = load_robot("g1", sensors="none")
    q0 = robot.standing_configuration()
    sampler = SurfaceSampler(robot)
    sampler.set_configuration(q0)
    push = sampler.sample(
        np.random.default_rng(4), links={"pelvis_contour_link"}, force_range=(40, 40)
    )
    q, tau_push, _, _ = static_standing(robot, q0, contacts=[push])
    _, tau_idle, _, _ = static_standing(robot, q0)
    c = np.full(robot.nj, 0.5)
    cal = Calibration(
        joint_names=robot.joint_names,
        coulomb=c,
        viscous=np.zeros(robot.nj),
        smoothing_velocity=0.02,
        joint_offset=np.zeros(robot.nj),
    )
    cfg = EstimatorConfig.noisy_sensors(
        known_contacts=robot.feet,
        method="jt",
        calibration=cal,
        isolation_window=0.01,
        best_guess_chi2=True,
        stiction_band=True,
    )
    rng = np.random.default_rng(7)
    friction = c * rng.uniform(-0.9, 0.9, robot.nj)  # held by the joints at rest
    est = Estimator(robot, cfg)
    pelvis = push.joint_id
    reported = 0
    for k in range(800):
        tau = (tau_idle if k < 600 else tau_push) + friction
        v = np.zeros(robot.nv)
        v[6:] = 1e-3 * rng.standard_normal(robot.nj)  # well below v_s: every joint at rest
        m = Measurement(t=k * cfg.dt, q=q, v=v, tau=tau + 0.1 * rng.standard_normal(robot.nj))
        e = est.step(m)
        if k < 630:
            continue
        free = [x for x in e.contacts if x.kind != "end_effector"]
        reported += bool(free)
        for x in free:
            assert not (x.isolated and x.body_joint != pelvis), (k, x.link, x.isolated)
    assert reported > 120  # the push is seen in most ticks (the test is not vacuous)
