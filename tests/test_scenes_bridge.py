"""Bridge conventions: MuJoCo state and F/T readings against the estimator's Pinocchio model."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from scenes import Push, SimConfig, Simulation


@pytest.fixture(scope="module")
def pushed_talos():
    sim = Simulation(SimConfig(robot="talos", sensors="paper", settle=0.2))
    sim.add_push(
        Push(link="arm_left_4_link", point_link=(0.0, 0.05, -0.1), force_world=(10.0, -30.0, 5.0))
    )
    sim.add_push(
        Push(link="leg_right_3_link", point_link=(0.05, 0.0, -0.2), force_world=(-20.0, 0.0, 0.0))
    )
    sim.step(30)
    m0 = sim.measurement()
    truth = sim.truth()
    ft = m0.ft.copy()
    sim.step()
    m1 = sim.measurement()
    return sim, m0, m1, truth, ft


def _pin_acceleration(m0, m1, dt):
    """Acceleration of tick 0 in Pinocchio's local convention from two consecutive samples."""
    r0 = pin.Quaternion(m0.q[6], *m0.q[3:6]).toRotationMatrix()
    r1 = pin.Quaternion(m1.q[6], *m1.q[3:6]).toRotationMatrix()
    a = (m1.v - m0.v) / dt
    vw0, vw1 = r0 @ m0.v[:3], r1 @ m1.v[:3]
    a[:3] = r0.T @ (vw1 - vw0) / dt - np.cross(m0.v[3:6], m0.v[:3])
    return a


def _external_forces(robot, data, truth):
    fext = [pin.Force.Zero() for _ in range(robot.model.njoints)]
    for c in truth.contacts:
        j = robot.link_joint_id(c.link)
        f = c.wrench_world[:3]
        mom = np.cross(c.point_world, f) + c.wrench_world[3:]
        fext[j] += data.oMi[j].actInv(pin.Force(f, mom))
    return fext


def test_dynamics_with_true_contacts_reproduce_measured_torques(pushed_talos):
    sim, m0, m1, truth, _ = pushed_talos
    robot = sim.robot
    model, data = robot.model, robot.model.createData()
    a = _pin_acceleration(m0, m1, sim.dt)
    pin.forwardKinematics(model, data, m0.q)
    tau = pin.rnea(model, data, m0.q, m0.v, a, _external_forces(robot, data, truth))
    assert np.abs(tau[:6]).max() < 1e-6 * 900  # base: no actuation
    np.testing.assert_allclose(tau[6:], m0.tau, atol=1e-6 * 900)


def test_ft_readings_equal_pinocchio_internal_wrench(pushed_talos):
    sim, m0, m1, truth, ft = pushed_talos
    robot = sim.robot
    model, data = robot.model, robot.model.createData()
    a = _pin_acceleration(m0, m1, sim.dt)
    pin.forwardKinematics(model, data, m0.q)
    pin.rnea(model, data, m0.q, m0.v, a, _external_forces(robot, data, truth))
    checked = 0
    for s in robot.sensors:
        if not s.at_joint:
            continue
        expected = s.placement_joint.actInv(data.f[s.joint_id]).vector
        np.testing.assert_allclose(
            ft[s.index], expected, atol=1e-6 * max(1.0, np.abs(expected).max())
        )
        checked += 1
    assert checked == 7  # feet, hips, shoulders, torso


def test_wrist_sensor_carries_the_hand_weight_when_fixed():
    sim = Simulation(SimConfig(robot="talos", mode="fixed", sensors="distal"))
    sim.step(1)
    m = sim.measurement()
    robot = sim.robot
    s = robot.sensor("left_hand")
    # static: parent supports the carried subtree against gravity
    d = sim.data
    mass, com = 0.0, np.zeros(3)
    for link in s.links:
        b = sim.built.body[link]
        mass += sim.model.body_mass[b]
        com += sim.model.body_mass[b] * d.xipos[b]
    com /= mass
    site = d.site(f"ft_{s.name}")
    R = site.xmat.reshape(3, 3)
    f_world = np.array([0.0, 0.0, 9.81 * mass])
    m_world = np.cross(com - site.xpos, f_world)
    # the first tick starts at rest: acceleration is small but not zero; compare loosely
    np.testing.assert_allclose(m.ft[s.index, :3], R.T @ f_world, atol=0.05 * 9.81 * mass)
    np.testing.assert_allclose(m.ft[s.index, 3:], R.T @ m_world, atol=0.05)
    assert mass > 1.0


def test_state_round_trip_matches_estimator_kinematics():
    sim = Simulation(SimConfig(robot="g1", mode="floating", sensors="distal"))
    rng = np.random.default_rng(3)
    d = sim.data
    d.qvel[: sim.built.nv_robot] = rng.normal(size=sim.built.nv_robot)
    d.qpos[3:7] = rng.normal(size=4)
    d.qpos[3:7] /= np.linalg.norm(d.qpos[3:7])
    sim.step()
    m = sim.measurement()
    robot = sim.robot
    model, data = robot.model, robot.model.createData()
    pin.forwardKinematics(model, data, m.q, m.v)
    pin.updateFramePlacements(model, data)
    for link in ("left_wrist_yaw_link", "right_ankle_roll_link", "head_link", "pelvis"):
        fid = robot.link_frame_id(link)
        b = sim.built.body[link]
        np.testing.assert_allclose(data.oMf[fid].translation, d.xpos[b], atol=1e-9)
        np.testing.assert_allclose(data.oMf[fid].rotation, d.xmat[b].reshape(3, 3), atol=1e-9)
    # velocity of the wrist: Pinocchio (local convention) vs MuJoCo's body velocity
    import mujoco

    fid = robot.link_frame_id("left_wrist_yaw_link")
    b = sim.built.body["left_wrist_yaw_link"]
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(sim.model, d, mujoco.mjtObj.mjOBJ_XBODY, b, vel, 1)
    v_pin = pin.getFrameVelocity(model, data, fid, pin.ReferenceFrame.LOCAL)
    np.testing.assert_allclose(v_pin.angular, vel[:3], atol=1e-9)
    np.testing.assert_allclose(v_pin.linear, vel[3:], atol=1e-9)


def test_custom_sensor_with_offset_placement_reads_in_its_own_frame():
    from estimator import FTSensorSpec

    placement = pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.2, 1.0), np.array([0.02, -0.01, -0.15]))
    specs = [
        FTSensorSpec(name="knee", link="leg_left_4_link", placement_link=placement),
        FTSensorSpec(name="elbow", link="arm_right_4_link"),
    ]
    sim = Simulation(SimConfig(robot="talos", sensors=specs, settle=0.1))
    sim.add_push(Push(link="leg_left_4_link", point_link=(0.08, 0, -0.2), force_world=(-30, 5, 0)))
    sim.step(20)
    m0, truth = sim.measurement(), sim.truth()
    sim.step()
    m1 = sim.measurement()
    robot = sim.robot
    model, data = robot.model, robot.model.createData()
    a = _pin_acceleration(m0, m1, sim.dt)
    pin.forwardKinematics(model, data, m0.q)
    pin.rnea(model, data, m0.q, m0.v, a, _external_forces(robot, data, truth))
    for s in robot.sensors:
        expected = s.placement_joint.actInv(data.f[s.joint_id]).vector
        np.testing.assert_allclose(m0.ft[s.index], expected, atol=1e-6 * np.abs(expected).max())
    assert np.abs(m0.ft[0]).max() > 10.0


def test_noise_drawn_in_blocks_equals_one_draw_per_channel_and_tick():
    from scenes.bridge import ChannelNoise, NoiseConfig, NoiseModel

    cfg = NoiseConfig(
        v=ChannelNoise(std=1e-3),
        tau=ChannelNoise(std=0.1, bias=0.5),
        ft_force=ChannelNoise(std=1.0),
        ft_torque=ChannelNoise(bias=0.2, delay=1),
        seed=11,
    )
    model = NoiseModel(cfg)
    rng = np.random.default_rng(11)
    data = np.random.default_rng(0)
    nq, nv, nj, s = 9, 8, 2, 3
    prev_ft = None
    for _ in range(NoiseModel.BLOCK + 40):  # across a block boundary
        q = data.standard_normal(nq)
        v, tau, ft = (
            data.standard_normal(nv),
            data.standard_normal(nj),
            data.standard_normal((s, 6)),
        )
        got = model.apply_all(q, v, tau, ft)
        np.testing.assert_array_equal(got[0], q)
        np.testing.assert_array_equal(got[1], v + 1e-3 * rng.standard_normal(nv))
        np.testing.assert_array_equal(got[2], (tau + 0.5) + 0.1 * rng.standard_normal(nj))
        np.testing.assert_array_equal(got[3][:, :3], ft[:, :3] + 1.0 * rng.standard_normal((s, 3)))
        torque = (prev_ft if prev_ft is not None else ft)[:, 3:] + 0.2
        np.testing.assert_array_equal(got[3][:, 3:], torque)
        prev_ft = ft


def test_configuration_noise_moves_position_and_joints_and_rotates_the_base_quaternion():
    from scenes.bridge import ChannelNoise, NoiseConfig, NoiseModel

    std = 2e-3
    model = NoiseModel(NoiseConfig(q=ChannelNoise(std=std), seed=5))
    rng = np.random.default_rng(5)  # the model's draws, q's part of each tick: p, rotation, joints
    data = np.random.default_rng(1)
    nq = 12
    for _ in range(NoiseModel.BLOCK + 10):  # across a block boundary
        quat = data.standard_normal(4)
        q = np.r_[data.standard_normal(3), quat / np.linalg.norm(quat), data.standard_normal(5)]
        got = model.apply_all(q, np.zeros(11), np.zeros(5), None)[0]
        z = std * rng.standard_normal(nq - 1)
        np.testing.assert_array_equal(got[:3], q[:3] + z[:3])
        np.testing.assert_array_equal(got[7:], q[7:] + z[6:])
        # the base orientation turned by the rotation vector z[3:6] (in the base frame)
        angle = np.linalg.norm(z[3:6])
        dx, dy, dz = z[3:6] / angle * np.sin(angle / 2)
        dw = np.cos(angle / 2)
        x, y, zq, w = q[3:7]
        want = np.array(
            [
                w * dx + x * dw + y * dz - zq * dy,
                w * dy - x * dz + y * dw + zq * dx,
                w * dz + x * dy - y * dx + zq * dw,
                w * dw - x * dx - y * dy - zq * dz,
            ]
        )
        np.testing.assert_allclose(got[3:7], want / np.linalg.norm(want), rtol=0, atol=1e-15)
        assert abs(np.linalg.norm(got[3:7]) - 1.0) < 1e-15
