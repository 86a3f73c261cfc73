import numpy as np
import pinocchio as pin

from estimator.dynamics import MomentumObserver
from estimator.synth import ideal_filter, simulate


def _moving_trajectory(robot, steps=400, dt=1e-3, seed=0):
    rng = np.random.default_rng(seed)
    model = robot.model
    q0 = pin.neutral(model)
    q0[7:] = rng.uniform(-0.3, 0.3, robot.nj)
    v0 = np.r_[rng.normal(0, 0.5, 3), rng.normal(0, 1.5, 3), rng.normal(0, 0.5, robot.nj)]
    phase = rng.uniform(0, 2 * np.pi, robot.nj)
    hand = robot.link_joint_id("arm_left_7_link")
    knee = robot.link_joint_id("leg_right_4_link")

    def torque(k, q, v):
        return 5.0 * np.sin(0.02 * k + phase) - 2.0 * v[6:]

    def wrenches(k, q, v):
        s = np.sin(0.01 * k)
        return {
            hand: np.array([20 * s, -10, 15, 1.0, -2.0 * s, 0.5]),
            knee: np.array([0, 30 * (k > 150), -5, 0, 0, 2.0]),
        }

    return simulate(robot, q0=q0, v0=v0, steps=steps, dt=dt, torque=torque, wrenches=wrenches)


def test_observer_equals_ideal_filter_of_true_external_force_on_moving_rotating_base(
    talos_none,
):
    dt, gain = 1e-3, 500.0
    traj = _moving_trajectory(talos_none, dt=dt)
    assert np.abs(traj.v[:, 3:6]).max() > 1.0  # the base really rotates
    obs = MomentumObserver(talos_none, gain=gain, dt=dt)
    r = np.array(
        [
            obs.update(t, q, v, np.r_[np.zeros(6), tau]).copy()
            for t, q, v, tau in zip(traj.t, traj.q, traj.v, traj.tau, strict=True)
        ]
    )
    ref = ideal_filter(traj.tau_ext, gain, dt)
    rel = np.abs(r - ref).max() / np.abs(traj.tau_ext).max()
    assert rel <= 1e-8, rel


def test_observer_is_wrong_without_the_world_frame_velocity_difference(talos_none):
    # guards the test above: naive local differencing of v must fail the same check
    dt, gain = 1e-3, 500.0
    traj = _moving_trajectory(talos_none, dt=dt)
    model, data = talos_none.model, talos_none.model.createData()
    r = np.zeros(model.nv)
    rs = [r.copy()]
    for k in range(1, len(traj.t)):
        a = (traj.v[k] - traj.v[k - 1]) / dt
        raw = (
            pin.rnea(model, data, traj.q[k - 1], traj.v[k - 1], a)
            - np.r_[np.zeros(6), traj.tau[k - 1]]
        )
        r = r + gain * dt * (raw - r)
        rs.append(r.copy())
    ref = ideal_filter(traj.tau_ext, gain, dt)
    rel = np.abs(np.array(rs) - ref).max() / np.abs(traj.tau_ext).max()
    assert rel > 1e-4
