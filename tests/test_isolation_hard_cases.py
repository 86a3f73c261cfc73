"""Isolation on the hard cases a referee draws, with exact data (tau_ext = sum J^T F).

Loaded end effectors carry pushing forces anywhere on their hulls, the collision lies on any
other body (trunk, pelvis, legs included); a contact reported isolated must be right (1e-6 m),
every other case must say that it is ambiguous, and give a best guess where it can.
"""

import numpy as np
import pinocchio as pin
import pytest

from estimator import EstimatorConfig, LoadCompensator, StaticIsolator, load_robot
from estimator.isolation import search
from estimator.sampling import (
    SampledContact,
    SurfaceSampler,
    generalized_force,
    random_configuration,
    static_readings,
)
from estimator.types import ContactEstimate, Estimate

EXACT = dict(
    joint_threshold=1e-3,
    base_force_threshold=1e-3,
    base_moment_threshold=1e-3,
    sensor_force_threshold=1e-3,
    sensor_moment_threshold=1e-3,
    rank_tolerance=1e-9,
    max_pure_moment_lever=1e-6,
)


@pytest.fixture(scope="module")
def g1_none():
    return load_robot("g1", sensors="none")


def _rank_deficit(robot, data, q, contacts) -> int:
    """Exact 6-D RD of the true contacts (stacked world Jacobians, SVD)."""
    pin.computeJointJacobians(robot.model, data, q)
    stacked = np.vstack(
        [
            pin.getJointJacobian(robot.model, data, c.joint_id, pin.ReferenceFrame.WORLD)
            for c in contacts
        ]
    )
    s = np.linalg.svd(stacked, compute_uv=False)
    return 6 * len(contacts) - int(np.sum(s > 1e-9 * s[0]))


def _referee_cases(robot, n, seed, end_effectors, standing=False):
    """Pushing forces (60 deg cone) anywhere on the hulls of the end effectors' rigid bodies,
    plus one collision anywhere else with a clear line of action."""
    rng = np.random.default_rng(seed)
    sampler = SurfaceSampler(robot, max_angle_deg=60.0)
    data = robot.model.createData()
    ee_joints = {robot.link_joint_id(link) for link in end_effectors}
    hull = {
        link: {p.link for p in robot.collision.pieces if p.joint_id == robot.link_joint_id(link)}
        for link in end_effectors
    }
    other = {p.link for p in robot.collision.pieces if p.joint_id not in ee_joints}
    for _ in range(n):
        q = robot.standing_configuration() if standing else random_configuration(robot, rng)
        sampler.set_configuration(q)
        contacts = [sampler.sample(rng, links=hull[link]) for link in end_effectors]
        contacts.append(sampler.sample(rng, links=other))
        tau = generalized_force(robot, data, q, contacts)
        yield q, contacts, tau, _rank_deficit(robot, data, q, contacts)


def _check_no_silent_failure(est: Estimate, truth) -> None:
    """Every contact reported isolated is a true one: within 1e-6 m of a true point."""
    for c in est.contacts:
        if c.isolated and c.kind == "collision":
            nearest = min(np.linalg.norm(c.point_world - t.point_world) for t in truth)
            assert nearest <= 1e-6, (c.link, nearest, est.message)
        if not c.isolated:
            assert est.ambiguous
        if c.guess:
            assert not c.isolated and np.all(np.isfinite(c.point_world))


@pytest.mark.parametrize("robot_name", ["talos_none", "g1_none"])
def test_four_loaded_end_effectors_and_a_collision_anywhere_are_isolated_exactly(
    robot_name, request
):
    robot = request.getfixturevalue(robot_name)
    ees = tuple(link for link, _ in robot.end_effectors)
    iso = StaticIsolator(robot, EstimatorConfig(method="jt", known_contacts=ees, **EXACT))
    full_rank = 0
    for q, contacts, tau, rd in _referee_cases(robot, 14, seed=2, end_effectors=ees):
        est = iso(q, tau)
        _check_no_silent_failure(est, contacts)
        if rd > 0:
            assert est.ambiguous, est.message
            continue
        full_rank += 1
        collision = contacts[-1]
        found = [c for c in est.contacts if c.kind == "collision"]
        assert not est.ambiguous, est.message
        assert len(found) == 1 and found[0].isolated
        assert np.linalg.norm(found[0].point_world - collision.point_world) <= 1e-6
        assert np.linalg.norm(found[0].wrench_world[:3] - collision.force_world) <= 1e-6 * (
            np.linalg.norm(collision.force_world)
        )
    assert full_rank >= 4


def test_default_thresholds_never_report_a_wrong_body_as_isolated(talos_none):
    # with the default (noise-level) thresholds a wrong body often leaves a residual below
    # every threshold; the residuals are compared on the data's own scale instead
    ees = tuple(link for link, _ in talos_none.end_effectors)
    iso = StaticIsolator(talos_none, EstimatorConfig(method="jt", known_contacts=ees))
    isolated = 0
    for q, contacts, tau, _ in _referee_cases(talos_none, 14, seed=4, end_effectors=ees):
        est = iso(q, tau)
        for c in est.contacts:
            if c.isolated and c.kind == "collision":
                isolated += 1
                # (default rank tolerance: 1e-6 m is for exact rank decisions; 1e-5 here)
                assert np.linalg.norm(c.point_world - contacts[-1].point_world) <= 1e-5
    assert isolated >= 4


def test_standing_on_both_feet_without_ft_isolates_full_rank_collisions(talos_none):
    feet = tuple(link for link, _ in talos_none.end_effectors[:2])
    iso = StaticIsolator(talos_none, EstimatorConfig(method="jt", known_contacts=feet, **EXACT))
    full_rank = 0
    for q, contacts, tau, rd in _referee_cases(
        talos_none, 12, seed=5, end_effectors=feet, standing=True
    ):
        est = iso(q, tau)
        _check_no_silent_failure(est, contacts)
        if rd == 0:
            full_rank += 1
            found = [c for c in est.contacts if c.kind == "collision"]
            assert len(found) == 1 and not est.ambiguous, est.message
            assert np.linalg.norm(found[0].point_world - contacts[-1].point_world) <= 1e-6
        else:
            assert est.ambiguous
    assert full_rank >= 4


@pytest.mark.parametrize("link", ["leg_left_3_link", "leg_left_4_link"])
def test_a_push_on_a_planted_leg_is_a_best_guess_on_its_link_with_rivals(talos_none, link):
    # thigh and shin share every joint with the planted foot's chain above them: for any point
    # of the link some force (with a changed foot wrench) explains the joint torques, so the
    # push cannot be isolated; the best guess lies on the link, the rivals are named
    robot = talos_none
    feet = robot.feet
    iso = StaticIsolator(robot, EstimatorConfig(method="jt", known_contacts=feet, **EXACT))
    q = robot.standing_configuration()
    sampler = SurfaceSampler(robot, max_angle_deg=60.0)
    sampler.set_configuration(q)
    rng = np.random.default_rng(3)
    data = robot.model.createData()

    def hull(x):
        return {p.link for p in robot.collision.pieces if p.joint_id == robot.link_joint_id(x)}

    contacts = [sampler.sample(rng, links=hull(x), force_range=(300, 400)) for x in feet]
    contacts.append(sampler.sample(rng, links={link}))
    est = iso(q, generalized_force(robot, data, q, contacts))
    assert est.ambiguous
    (push,) = [c for c in est.contacts if c.kind != "end_effector"]
    assert not push.isolated and push.guess and push.link == link
    assert np.isfinite(push.point_world).all() and push.spread > 0
    assert "base_link" in push.alternatives and "base_link" in est.message
    # the rivals change the feet's wrenches too: neither is reported as determined
    assert all(not c.isolated for c in est.contacts if c.kind == "end_effector")


def test_two_contacts_in_one_segment_are_never_one_isolated_contact(talos_paper):
    # right forearm and upper arm pushed together (paper layout): the sum of two forces has a
    # moment along its line, the joint torques inside the segment disagree with one contact
    robot = talos_paper
    rng = np.random.default_rng(11)
    sampler = SurfaceSampler(robot, max_angle_deg=60.0)
    comp = LoadCompensator(robot)
    data = robot.model.createData()
    isolators = [StaticIsolator(robot, EstimatorConfig(method=m, **EXACT)) for m in ("auto", "ft")]
    default = StaticIsolator(robot, EstimatorConfig(method="auto"))
    levered = 0
    for _ in range(6):
        q = random_configuration(robot, rng)
        sampler.set_configuration(q)
        a = sampler.sample(rng, links={"arm_right_3_link"})
        b = sampler.sample(rng, links={"arm_right_5_link"})
        tau = generalized_force(robot, data, q, [a, b])
        ft = static_readings(robot, comp, data, q, [a, b])
        assert isolators[0].true_rank_deficit(q, [a.link, b.link]) > 0
        for iso in isolators:
            est = iso(q, tau, ft)
            assert est.ambiguous and est.message
            assert not any(c.isolated for c in est.contacts)
            assert any(c.guess for c in est.contacts)
        # default thresholds: a summed wrench with a moment along its line beyond
        # max_pure_moment_lever is not one pushing force (the check of the joint-torque path)
        w = a.wrench_origin + b.wrench_origin
        if abs(w[:3] @ w[3:]) / (w[:3] @ w[:3]) > EstimatorConfig().max_pure_moment_lever:
            levered += 1
            est = default(q, tau, ft)
            assert est.ambiguous and not any(c.isolated for c in est.contacts), est.message
    assert levered >= 2


def test_a_collision_on_a_gripper_finger_beyond_a_known_hand_is_flagged_not_absorbed(
    talos_paper,
):
    # the wrist F/T sensor sees the hand's load plus the finger's; the known end effector would
    # take both as its wrench. The gripper joint inside the segment shows the finger's load,
    # which no wrench on the hand's own body produces: the hand's wrench is not determined
    robot = talos_paper
    rng = np.random.default_rng(5)
    sampler = SurfaceSampler(robot, max_angle_deg=60.0)
    comp = LoadCompensator(robot)
    data = robot.model.createData()
    hand = "wrist_right_ft_tool_link"
    finger = "gripper_right_motor_double_link"
    hand_links = {p.link for p in robot.collision.pieces if p.joint_id == robot.link_joint_id(hand)}
    iso = StaticIsolator(robot, EstimatorConfig(method="auto", known_contacts=(hand,), **EXACT))
    flagged = 0
    for _ in range(4):
        q = random_configuration(robot, rng)
        sampler.set_configuration(q)
        contacts = [sampler.sample(rng, links=hand_links), sampler.sample(rng, links={finger})]
        tau = generalized_force(robot, data, q, contacts)
        ft = static_readings(robot, comp, data, q, contacts)
        est = iso(q, tau, ft)
        (ee,) = [c for c in est.contacts if c.link == hand]
        finger_torque = tau[robot.v_index(robot.link_joint_id(finger))]
        if abs(finger_torque) > 1e-3:  # the data show the finger's load
            flagged += 1
            assert est.ambiguous and not ee.isolated, est.message
            assert "gripper" in est.message
            assert est.rank_deficit > 0  # hand and finger: the explanation is not unique
        # with the hand alone, its wrench is the data's
        only_hand = contacts[:1]
        tau = generalized_force(robot, data, q, only_hand)
        ft = static_readings(robot, comp, data, q, only_hand)
        est = iso(q, tau, ft)
        (ee,) = [c for c in est.contacts if c.link == hand]
        assert ee.isolated and not est.ambiguous and est.rank_deficit == 0, est.message
        assert np.allclose(ee.wrench_world[:3], only_hand[0].force_world, atol=1e-6)
    assert flagged >= 2


def test_a_search_cut_short_by_its_budget_says_so(talos_none, monkeypatch):
    ees = tuple(link for link, _ in talos_none.end_effectors)
    iso = StaticIsolator(talos_none, EstimatorConfig(method="jt", known_contacts=ees, **EXACT))
    q, contacts, tau, _ = next(_referee_cases(talos_none, 1, seed=2, end_effectors=ees))
    assert not iso(q, tau).truncated
    monkeypatch.setattr(search, "SEARCH_BUDGET", 3)
    est = iso(q, tau)
    assert est.truncated and est.ambiguous and "budget" in est.message
    assert est.to_json()["truncated"] is True
    _check_no_silent_failure(est, contacts)


def test_wrenches_that_cancel_beyond_the_data_scale_are_flagged(talos_none, monkeypatch):
    # two hands squeezing: their generalized forces partly cancel (amplification ~1-3), which
    # is physical; a bound below that flags the same case, with the reason in the message
    robot = talos_none
    hands = tuple(link for link, _ in robot.end_effectors[2:])
    iso = StaticIsolator(robot, EstimatorConfig(method="jt", known_contacts=hands, **EXACT))
    q = robot.nominal_configuration()
    data = robot.model.createData()
    pin.computeJointJacobians(robot.model, data, q)
    pin.updateFramePlacements(robot.model, data)
    points = [data.oMf[robot.link_frame_id(link)].translation for link in hands]
    f = 50.0 * (points[1] - points[0]) / np.linalg.norm(points[1] - points[0])
    tau = np.zeros(robot.nv)
    for link, p, sign in zip(hands, points, (1.0, -1.0), strict=True):
        jac = pin.getJointJacobian(
            robot.model, data, robot.link_joint_id(link), pin.ReferenceFrame.WORLD
        )
        tau += jac.T @ np.r_[sign * f, np.cross(p, sign * f)]
    est = iso(q, tau)
    assert not est.ambiguous and all(c.isolated for c in est.contacts)
    monkeypatch.setattr(search, "MAX_AMPLIFICATION", 1.0)
    est = iso(q, tau)
    assert est.ambiguous and "cancel" in est.message
    assert not any(c.isolated for c in est.contacts)


def test_best_guess_fields_are_in_the_json_and_isolated_contacts_have_no_spread():
    c = ContactEstimate(
        link="a",
        point_world=np.zeros(3),
        wrench_world=np.zeros(6),
        method="jt",
        kind="collision",
        isolated=True,
        segment="root",
        body_joint=1,
    )
    assert c.spread == 0.0 and not c.guess and c.alternatives == ()
    g = ContactEstimate(
        link="a",
        point_world=np.zeros(3),
        wrench_world=np.zeros(6),
        method="jt",
        kind="unisolated",
        isolated=False,
        segment="root",
        body_joint=1,
        guess=True,
        spread=0.1,
        alternatives=("b",),
    )
    out = g.to_json()
    assert out["guess"] is True and out["spread"] == 0.1 and out["alternatives"] == ["b"]
    assert Estimate(t=0.0).to_json()["truncated"] is False


def test_screening_fits_equal_the_full_least_squares_fits(talos_none):
    # the search screens every option by Frisch-Waugh-Lovell (one SVD of the others, one small
    # SVD per option); each screening fit equals the stacked least-squares fit of its set
    robot = talos_none
    ees = tuple(link for link, _ in robot.end_effectors)
    static = StaticIsolator(robot, EstimatorConfig(method="jt", known_contacts=ees, **EXACT))
    iso = static._analyser.iso
    q, _, tau, _ = next(_referee_cases(robot, 1, seed=6, end_effectors=ees))
    iso.update_kinematics(q)
    cands = [c for c in iso.known]
    rows = iso.all_rows
    thr = iso.row_threshold[rows]
    options = [j for j in range(2, robot.model.njoints) if j in iso.body_pieces][:12]
    fits = iso._extensions(cands, options, rows, tau[rows], thr, {})
    for b, f in zip(options, fits, strict=True):
        trial = [*cands, search.Candidate(joint=b, kind="free", link=robot.joint_first_link(b))]
        full = iso.fit_set(trial, rows, tau[rows], thr, {})
        assert f.rank == full.rank and f.deficit == full.deficit
        scale = max(1.0, np.abs(full.w).max())
        if full.deficit == 0:
            assert np.abs(f.w - full.w).max() <= 1e-7 * scale
        assert abs(f.resid_norm - full.resid_norm) <= 1e-9 * max(1.0, np.linalg.norm(tau))


def _standing_on_both_feet(robot, foot_force: tuple[float, float]):
    """(q, data, sampler, rng, feet): the standing configuration, a surface sampler set to it
    (pushes within 60 deg of the inward normal), a seeded rng and a load on each foot's hull
    (``end_effector`` contacts, |f| in ``foot_force``)."""
    q = robot.standing_configuration()
    data = robot.model.createData()
    sampler = SurfaceSampler(robot, max_angle_deg=60.0)
    sampler.set_configuration(q)
    rng = np.random.default_rng(5)

    def hull(x):
        return {p.link for p in robot.collision.pieces if p.joint_id == robot.link_joint_id(x)}

    feet = [sampler.sample(rng, links=hull(x), force_range=foot_force) for x in robot.feet]
    for c in feet:
        c.end_effector = True
    return q, data, sampler, rng, feet


@pytest.mark.parametrize("link", ["leg_left_3_link", "leg_left_4_link"])
def test_a_planted_leg_push_is_unidentifiable_from_joint_torques_and_found_with_ankle_ft(link):
    # standing on both feet, no F/T: on the pushed leg the hip rows repeat the base rows (the
    # same subtree wrench), so the knee and ankle rows are all that is left to tell the foot's
    # 6 unknowns from the push's 3: a push at ANOTHER point of the link, with other foot
    # wrenches, gives the same joint torques (to rounding). With the ankle F/T sensors
    # (layout distal) the foot wrenches are measured and the push is located exactly.
    robot = load_robot("talos", sensors="none")
    q, data, sampler, rng, feet = _standing_on_both_feet(robot, (300, 400))
    first = sampler.sample(rng, links={link})
    second = sampler.sample(rng, links={link})
    while np.linalg.norm(second.point_world - first.point_world) < 0.05:
        second = sampler.sample(rng, links={link})
    tau = generalized_force(robot, data, q, [*feet, first])
    # the other point: its force and both foot wrenches from tau (15 unknowns, least squares)
    pin.computeJointJacobians(robot.model, data, q)
    jac = {
        c.joint_id: pin.getJointJacobian(robot.model, data, c.joint_id, pin.ReferenceFrame.WORLD)
        for c in [*feet, second]
    }
    force_map = np.vstack([np.eye(3), pin.skew(second.point_world)])
    a = np.hstack(
        [jac[feet[0].joint_id].T, jac[feet[1].joint_id].T, jac[second.joint_id].T @ force_map]
    )
    x = np.linalg.lstsq(a, tau, rcond=None)[0]
    assert np.linalg.norm(tau - a @ x) <= 1e-12 * np.linalg.norm(tau)
    f_other = x[12:]
    assert np.linalg.norm(f_other) > 1.0  # a real force at the other point
    other = SampledContact(
        link=link,
        joint_id=second.joint_id,
        point_world=second.point_world,
        normal_world=second.normal_world,
        force_world=f_other,
        moment_world=np.zeros(3),
    )
    tau_other = generalized_force(robot, data, q, [other])
    tau_other += jac[feet[0].joint_id].T @ x[:6] + jac[feet[1].joint_id].T @ x[6:12]
    assert np.linalg.norm(tau_other - tau) <= 1e-12 * np.linalg.norm(tau)
    # one set of joint torques, two true pushes: the estimator may isolate neither
    iso = StaticIsolator(robot, EstimatorConfig(method="jt", known_contacts=robot.feet, **EXACT))
    est = iso(q, tau)
    assert est.ambiguous and est.rank_deficit > 0
    assert not any(c.isolated for c in est.contacts)
    (push,) = [c for c in est.contacts if c.kind != "end_effector"]
    assert push.guess and push.link == link
    # the ankle sensors measure each foot's wrench: the push is located, to 1e-6 m
    distal = load_robot("talos", sensors="distal")
    comp = LoadCompensator(distal)
    ft = static_readings(distal, comp, distal.model.createData(), q, [*feet, first])
    iso_ft = StaticIsolator(
        distal, EstimatorConfig(method="auto", known_contacts=distal.feet, **EXACT)
    )
    est = iso_ft(q, tau, ft)
    (push,) = [c for c in est.contacts if c.kind != "end_effector"]
    assert not est.ambiguous and push.isolated and push.link == link
    assert np.linalg.norm(push.point_world - first.point_world) < 1e-6
    assert np.linalg.norm(push.wrench_world[:3] - first.force_world) < 1e-6 * np.linalg.norm(
        first.force_world
    )


def test_a_contact_below_the_thresholds_next_to_a_known_foot_leaves_no_isolated_wrench(g1_none):
    # G1, four end effectors known, one more force on the right ankle pitch link whose moment
    # about the ankle roll axis (the only joint between it and the foot) is 5e-4 N m: every
    # row of what the four end effectors leave is below the 1e-3 thresholds, yet the force
    # (50 N) moves into the foot's wrench. Exact data: the residual is far above rounding and
    # one more contact explains it exactly, so no wrench may be reported as isolated.
    robot = g1_none
    rng = np.random.default_rng(2)
    q = random_configuration(robot, rng, spread=0.2)
    data = robot.model.createData()
    sampler = SurfaceSampler(robot, max_angle_deg=60.0)
    sampler.set_configuration(q)
    ends = [*robot.feet, *robot.hands]
    contacts = []
    for link in ends:
        hull = {p.link for p in robot.collision.pieces if p.joint_id == robot.link_joint_id(link)}
        c = sampler.sample(rng, links=hull)
        c.end_effector = True
        contacts.append(c)
    hidden = sampler.sample(rng, links={"right_ankle_pitch_link"}, force_range=(50, 50))
    pin.computeJointJacobians(robot.model, data, q)
    roll = robot.model.getJointId("right_ankle_roll_joint")
    axis = pin.getJointJacobian(robot.model, data, roll, pin.ReferenceFrame.WORLD)[
        :, robot.model.idx_vs[roll]
    ]
    # joint torque of a force f at p: f . (v + w x p) with the axis' twist (v, w)
    g = axis[:3] + np.cross(axis[3:], hidden.point_world)
    f = hidden.force_world
    hidden.force_world = f - ((g @ f - 5e-4) / (g @ g)) * g
    contacts.append(hidden)
    tau = generalized_force(robot, data, q, contacts)
    iso = StaticIsolator(robot, EstimatorConfig(method="jt", known_contacts=tuple(ends), **EXACT))
    est = iso(q, tau)
    assert est.ambiguous and est.rank_deficit > 0
    assert "right_ankle_pitch_link" in est.message
    assert not any(c.isolated for c in est.contacts)
    _check_no_silent_failure(est, contacts)


@pytest.mark.parametrize("method", ["jt", "ft"])
def test_rank_deficit_is_never_zero_where_the_data_leave_a_same_segment_pair_open(
    talos_paper, method
):
    # two contacts inside one F/T segment (the referee's segment draw): where the estimate is
    # ambiguous and the true set is rank deficient, the reported RD (of the data's
    # explanation space) is not 0; where the pair is solved it is the true set's RD
    from estimator.ideal import (
        Drawer,
        _ideal_config,
        ft_rank_deficit,
        joint_torque_rank_deficit,
        score_case,
    )

    robot = talos_paper
    drawer = Drawer(robot, "segment", "referee")
    iso = StaticIsolator(robot, _ideal_config(method, drawer.known))
    comp = LoadCompensator(robot)
    data = robot.model.createData()
    rng = np.random.default_rng(11)
    ambiguous = 0
    for i in range(24):
        q, contacts = drawer.draw(rng, i)
        tau = generalized_force(robot, data, q, contacts)
        ft = static_readings(robot, comp, data, q, contacts) if method == "ft" else None
        rd = (joint_torque_rank_deficit if method == "jt" else ft_rank_deficit)(
            robot, data, q, contacts
        )
        est = iso(q, tau, ft)
        pin.forwardKinematics(robot.model, data, q)
        outcome = score_case(robot, data, contacts, est, tol=1e-6, force_tol=1e-6, time_ms=0.0)
        if outcome.success:
            assert est.rank_deficit <= rd
        elif rd > 0 and est.ambiguous:
            ambiguous += 1
            assert est.rank_deficit > 0, (i, est.message)
    assert ambiguous >= 12


def test_a_g1_pelvis_push_is_found_from_exact_joint_torques_but_a_hip_push_nearly_explains_it(
    g1_none,
):
    # G1 on both feet, no F/T: a push on the pelvis is isolated exactly from exact joint
    # torques, yet a push at some point of a hip pitch link, with other foot wrenches, leaves
    # a residual of a fraction of a newton metre: below the joints' static friction (0.5 N m
    # in section 7) and the torque noise, which is why under real sensors the estimator can
    # only give a best guess there (docs/evaluation/sensors/README.md). Not unidentifiable as
    # TALOS's thigh is (there the second point reproduces tau to rounding), but close.
    robot = g1_none
    q, data, sampler, rng, feet = _standing_on_both_feet(robot, (150, 200))
    push = sampler.sample(rng, links={"pelvis_contour_link"})
    tau = generalized_force(robot, data, q, [*feet, push])
    iso = StaticIsolator(robot, EstimatorConfig(method="jt", known_contacts=robot.feet, **EXACT))
    est = iso(q, tau)
    (found,) = [c for c in est.contacts if c.kind != "end_effector"]
    assert found.isolated and not est.ambiguous and est.rank_deficit == 0
    assert robot.link_joint_id(found.link) == push.joint_id
    assert np.linalg.norm(found.point_world - push.point_world) < 1e-6
    # the best of 200 points on the right hip pitch link: force and both foot wrenches fitted
    pin.computeJointJacobians(robot.model, data, q)

    def jac(joint_id):
        return pin.getJointJacobian(robot.model, data, joint_id, pin.ReferenceFrame.WORLD)

    feet_t = np.hstack([jac(c.joint_id).T for c in feet])
    best = np.inf
    for _ in range(200):
        other = sampler.sample(rng, links={"right_hip_pitch_link"})
        force_map = np.vstack([np.eye(3), pin.skew(other.point_world)])
        a = np.hstack([feet_t, jac(other.joint_id).T @ force_map])
        x = np.linalg.lstsq(a, tau, rcond=None)[0]
        best = min(best, float(np.linalg.norm(tau - a @ x)))
    assert 1e-6 < best < 0.5  # not exact, but under the friction level [N m]
