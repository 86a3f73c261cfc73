"""Generalized momentum observer, acceleration estimate and F/T load compensation.

Observer (paper Sec. III, discrete form). The generalized momentum p = M(q) v obeys
``dp/dt = tau + tau_ext + C^T v - g``. Over one sample [k-1, k] the exact discrete counterpart
for data integrated with an explicit velocity update is

    M_{k-1} a_{k-1} + n(q_{k-1}, v_{k-1}) = tau_{k-1} + tau_ext,{k-1}

where ``a_{k-1}`` is the velocity change over the sample in the coordinates the data were
integrated in: base linear velocity in the world frame, base angular velocity and joint
velocities as they are (MuJoCo's and most real state estimators' convention), mapped back to
Pinocchio's local convention. The observer residual

    r_k = r_{k-1} + K_O dt (M_{k-1} a_{k-1} + n_{k-1} - tau_{k-1} - r_{k-1})

is the momentum observer with the momentum difference taken with M_{k-1}; it equals the true
external generalized force passed through the discrete first-order filter with pole
1 - K_O dt. ``M a + n`` is evaluated with one RNEA call (no Coriolis matrix).

Acceleration estimate (paper Eq. for q-ddot-hat): qdd_hat = M^-1 (tau - n + r), by ABA.

Load compensation (paper Alg. 1): the external wrench on the subtree D_s carried by sensor s is
``F_ext(D_s) = F_dyn(D_s) - F_s`` where ``F_dyn`` is the wrench needed to move D_s with the
estimated acceleration under gravity (RNEA's internal wrench without external forces) and F_s the
reading. The external wrench on the segment between s and the sensors further out is
``F_ext(D_s) - sum_c F_ext(D_c)`` (children moved to s with their lever arm).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .model import RobotModel


def _quat_xyzw_to_matrix(quat: np.ndarray) -> np.ndarray:
    x, y, z, w = quat.tolist()
    n = 1.0 / (x * x + y * y + z * z + w * w)
    return np.array(
        (
            (1 - 2 * n * (y * y + z * z), 2 * n * (x * y - z * w), 2 * n * (x * z + y * w)),
            (2 * n * (x * y + z * w), 1 - 2 * n * (x * x + z * z), 2 * n * (y * z - x * w)),
            (2 * n * (x * z - y * w), 2 * n * (y * z + x * w), 1 - 2 * n * (x * x + y * y)),
        )
    )


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def velocity_change(
    q_prev: np.ndarray,
    v_prev: np.ndarray,
    q: np.ndarray,
    v: np.ndarray,
    dt: float,
    rot_prev: np.ndarray | None = None,
    rot_now: np.ndarray | None = None,
) -> np.ndarray:
    """Acceleration (nv,) in Pinocchio's local convention over one sample of length dt [s].

    The base's linear velocity is differenced in the world frame, then expressed in the base
    frame of the earlier sample with the transport term ``-omega x v_lin``.
    """
    a = (v - v_prev) / dt
    r_prev = _quat_xyzw_to_matrix(q_prev[3:7]) if rot_prev is None else rot_prev
    r_now = _quat_xyzw_to_matrix(q[3:7]) if rot_now is None else rot_now
    vw_prev = r_prev @ v_prev[:3]
    vw_now = r_now @ v[:3]
    a[:3] = r_prev.T @ (vw_now - vw_prev) / dt - _cross3(v_prev[3:6], v_prev[:3])
    return a


class MomentumObserver:
    """Discrete generalized momentum observer for a floating base (see module docstring).

    Attributes:
        r: (nv,) current estimate of the external generalized force [N, N m].
        last_acceleration: (nv,) velocity change over the last sample (local convention).
    """

    def __init__(self, robot: RobotModel, gain: float, dt: float) -> None:
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.gain = float(gain)
        self.dt = float(dt)
        self.reset()

    def reset(self) -> None:
        """Forget the history; the next sample starts the observer at r = 0."""
        nv = self.model.nv
        self.r = np.zeros(nv)
        self.last_acceleration = np.zeros(nv)
        self._q = None
        self._v = None
        self._tau = np.zeros(nv)
        self._t = None
        self.samples = 0

    def update(self, t: float, q: np.ndarray, v: np.ndarray, tau_full: np.ndarray) -> np.ndarray:
        """Feed sample k (q_k, v_k and the torque applied from k on); returns r_k."""
        rot = _quat_xyzw_to_matrix(q[3:7])
        if self._q is None:
            self._q, self._v, self._tau, self._t = q.copy(), v.copy(), tau_full.copy(), t
            self._rot = rot
            self.samples = 1
            return self.r
        dt = self.dt
        if self._t is not None and t > self._t:
            dt = t - self._t
        a = velocity_change(self._q, self._v, q, v, dt, self._rot, rot)
        self._rot = rot
        ma_plus_n = pin.rnea(self.model, self.data, self._q, self._v, a)
        tau_ext_raw = ma_plus_n - self._tau
        k_dt = min(self.gain * dt, 1.0)
        self.r = self.r + k_dt * (tau_ext_raw - self.r)
        self.last_acceleration = a
        self._q, self._v, self._tau, self._t = q.copy(), v.copy(), tau_full.copy(), t
        self.samples += 1
        return self.r


class LoadCompensator:
    """Dynamic load compensation of every F/T sensor, recursive over the sensor tree."""

    def __init__(self, robot: RobotModel, gravity=(0.0, 0.0, -9.81)) -> None:
        self.robot = robot
        self.model = robot.model.copy()
        self.model.gravity = pin.Motion(np.r_[np.asarray(gravity, dtype=float), np.zeros(3)])
        self.data = self.model.createData()
        sensors = robot.sensors
        self.n = len(sensors)
        # constant force maps: sensor frame -> joint frame
        self.x_sensor_to_joint = np.array(
            [s.placement_joint.toActionMatrixInverse().T for s in sensors]
        ).reshape(self.n, 6, 6)
        self.partial = [
            (i, s.joint_id, s.partial_inertia_joint.matrix(), s.child_joints)
            for i, s in enumerate(sensors)
            if not s.at_joint
        ]
        self.at_joint = [(i, s.joint_id) for i, s in enumerate(sensors) if s.at_joint]
        # segment = subtree minus children subtrees
        self.segment_matrix = np.eye(self.n)
        index = {s.name: i for i, s in enumerate(sensors)}
        for s in sensors:
            for c in s.children:
                self.segment_matrix[s.index, index[c]] = -1.0
        self.joint_ids = np.array([s.joint_id for s in sensors], dtype=int)

    def subtree_dynamics_joint(self, q, v, a, data=None) -> np.ndarray:
        """(S, 6) wrench needed to move each sensor's subtree, in its joint frame [N, N m].

        Args:
            data: a Pinocchio Data on which RNEA(q, v, a) without external forces and with this
                compensator's gravity has just run (reused instead of running it again).
        """
        if data is None:
            data = self.data
            pin.rnea(self.model, data, q, v, a)
        out = np.empty((self.n, 6))
        for i, j in self.at_joint:
            out[i] = data.f[j].vector
        for i, j, inertia, children in self.partial:
            vj = data.v[j]
            f = pin.Force(inertia @ data.a_gf[j].vector)
            f += vj.cross(pin.Force(inertia @ vj.vector))
            for c in children:
                f += data.liMi[c].act(data.f[c])
            out[i] = f.vector
        return out

    def external_subtree_joint(self, q, v, a, ft: np.ndarray, data=None) -> np.ndarray:
        """(S, 6) external wrench on each sensor's subtree, joint frame [N, N m]."""
        dyn = self.subtree_dynamics_joint(q, v, a, data)
        return dyn - np.einsum("sij,sj->si", self.x_sensor_to_joint, ft)

    def readings_from_external(self, q, v, a, f_ext_joint: np.ndarray) -> np.ndarray:
        """Inverse map: the (S, 6) readings that a given external subtree wrench would produce."""
        dyn = self.subtree_dynamics_joint(q, v, a)
        x_inv = np.linalg.inv(self.x_sensor_to_joint)
        return np.einsum("sij,sj->si", x_inv, dyn - f_ext_joint)
