"""The search's quiet-child rule in units of noise (``EstimatorConfig.deepen_chi2``).

G1's elbow push under section 7's noise: the push moves the shoulder roll joint far over its
threshold but leaves the shoulder yaw joint's torque a few sigma, under its threshold (8
sigma). The search then starts on the shoulder roll body, and the plain rule (the child body
must halve the residual norm) hardly ever moves it into the arm, because the residual norm is
the noise of every row. In units of noise the shoulder yaw row decides: the chi-square rule
moves the contact into the arm (docs/evaluation/sensors/README.md, "G1 elbow").
"""

from __future__ import annotations

import numpy as np
import pytest

from estimator import EstimatorConfig, StaticIsolator, load_robot
from estimator.errors import EstimatorError
from estimator.pipeline import Estimator
from estimator.sampling import SurfaceSampler, generalized_force


@pytest.fixture(scope="module")
def g1():
    return load_robot("g1", sensors="none")


def _elbow_case(robot, q, rng_seed: int = 3):
    """(tau without noise, the push, row sigma): both feet loaded, a push on the left elbow
    link; each row's sigma such that the shoulder yaw torque is 4 sigma (under the 8 sigma
    threshold), the shoulder roll torque far over it."""
    data = robot.model.createData()
    sampler = SurfaceSampler(robot, max_angle_deg=30.0)
    sampler.set_configuration(q)
    rng = np.random.default_rng(rng_seed)

    def hull(x):
        return {p.link for p in robot.collision.pieces if p.joint_id == robot.link_joint_id(x)}

    feet = [sampler.sample(rng, links=hull(x), force_range=(150, 200)) for x in robot.feet]
    for c in feet:
        c.end_effector = True
    yaw = robot.model.joints[robot.model.getJointId("left_shoulder_yaw_joint")].idx_v
    roll = robot.model.joints[robot.model.getJointId("left_shoulder_roll_joint")].idx_v
    for _ in range(200):
        push = sampler.sample(rng, links={"left_elbow_link"}, force_range=(30, 30))
        tau = generalized_force(robot, data, q, [*feet, push])
        if abs(tau[yaw]) > 0.3 and abs(tau[roll]) > 10 * abs(tau[yaw]):
            break
    else:
        raise AssertionError("no elbow push with a small shoulder yaw torque found")
    sigma = np.full(robot.nv, 0.3)  # joint rows [N m]
    # base force [N] and moment [N m] rows: noisier (section 7: joint-velocity noise through
    # the mass matrix, times the observer gain)
    sigma[:3], sigma[3:6] = 10.0, 3.0
    sigma[yaw] = abs(tau[yaw]) / 4.0
    return tau, push, sigma, yaw


def _beyond_shoulder_roll(robot, link: str) -> bool:
    """Whether ``link``'s body is the shoulder yaw body or further out along the arm."""
    yaw_body = robot.link_joint_id("left_shoulder_yaw_link")
    j = robot.link_joint_id(link)
    while j > 0:
        if j == yaw_body:
            return True
        j = int(robot.model.parents[j])
    return False


def test_the_chi_square_rule_moves_an_elbow_push_past_a_quiet_shoulder_yaw_joint(g1):
    robot = g1
    q = robot.standing_configuration()
    tau0, push, sigma, yaw = _elbow_case(robot, q)
    cfg = EstimatorConfig(method="jt", known_contacts=robot.feet, rank_tolerance=1e-9)
    counts = {}
    for on in (False, True):
        iso = StaticIsolator(robot, cfg)
        inner = iso._analyser.iso
        inner.row_threshold[:] = 8.0 * sigma  # (in place: the thresholds are views)
        rng = np.random.default_rng(11)
        moved = 0
        for _ in range(20):
            tau = tau0 + sigma * rng.standard_normal(robot.nv)
            inner.deepen_sigma = sigma if on else None
            est = iso(q, tau)
            found = [c for c in est.contacts if c.kind != "end_effector"]
            moved += any(_beyond_shoulder_roll(robot, c.link) for c in found)
        counts[on] = moved
    # the plain rule leaves it on the shoulder roll body in most draws; the chi-square rule
    # moves it into the arm (the shoulder yaw or the elbow link) in most
    assert counts[False] <= 10, counts
    assert counts[True] >= 12 and counts[True] >= counts[False] + 5, counts


def test_deepen_chi2_is_checked_and_off_by_default(g1):
    assert EstimatorConfig().deepen_chi2 is False
    with pytest.raises(EstimatorError, match="deepen_chi2"):
        Estimator(g1, EstimatorConfig(method="jt", deepen_chi2="yes"))
