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
    """Rotation matrix of a quaternion given as (x, y, z, w); normalised first."""
    return pin.Quaternion(quat).normalized().toRotationMatrix()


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
    # R_prev^T (R_now v_now - R_prev v_prev) = (R_prev^T R_now) v_now - v_prev
    l0, l1, l2 = ((r_prev.T @ r_now) @ v[:3]).tolist()
    x, y, z, wx, wy, wz = v_prev[:6].tolist()
    a[:3] = (
        (l0 - x) / dt - (wy * z - wz * y),
        (l1 - y) / dt - (wz * x - wx * z),
        (l2 - z) / dt - (wx * y - wy * x),
    )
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

    def update(
        self, t: float, q: np.ndarray, v: np.ndarray, tau_full: np.ndarray, owned: bool = False
    ) -> np.ndarray:
        """Feed sample k (q_k, v_k and the torque applied from k on); returns r_k.

        Args:
            owned: the caller hands over q, v and tau_full and will not change them until the
                next call (they are kept without copying).
        """
        rot = _quat_xyzw_to_matrix(q[3:7])
        if not owned:
            q, v, tau_full = q.copy(), v.copy(), tau_full.copy()
        if self._q is None:
            self._q, self._v, self._tau, self._t = q, v, tau_full, t
            self._rot = rot
            self.samples = 1
            return self.r
        dt = self.dt
        if self._t is not None and t > self._t:
            dt = t - self._t
        a = velocity_change(self._q, self._v, q, v, dt, self._rot, rot)
        self._rot = rot
        ma_plus_n = pin.rnea(self.model, self.data, self._q, self._v, a)
        r = self.r
        self.r = r + min(self.gain * dt, 1.0) * (ma_plus_n - self._tau - r)
        self.last_acceleration = a
        self._q, self._v, self._tau, self._t = q, v, tau_full, t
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
        # sensors inside a body: the part of the body before the sensor (body inertia minus
        # the carried part, exact because inertia is linear in its dynamic parameters) and the
        # subtrees hanging off that part, both removed from the joint's RNEA wrench
        self._proximal = []
        for i, s in enumerate(sensors):
            if s.at_joint:
                continue
            body = self.model.inertias[s.joint_id]
            params = body.toDynamicParameters() - s.partial_inertia_joint.toDynamicParameters()
            massless = params[0] <= 1e-9 * max(body.mass, 1e-9)
            prox = pin.Inertia.Zero() if massless else pin.Inertia.FromDynamicParameters(params)
            others = [
                c
                for c in range(self.model.njoints)
                if self.model.parents[c] == s.joint_id and c not in s.child_joints
            ]
            self._proximal.append((i, s.joint_id, prox, others))
        self._joint_list = [s.joint_id for s in sensors]
        # segment = subtree minus children subtrees
        self.segment_matrix = np.eye(self.n)
        index = {s.name: i for i, s in enumerate(sensors)}
        for s in sensors:
            for c in s.children:
                self.segment_matrix[s.index, index[c]] = -1.0
        self.joint_ids = np.array([s.joint_id for s in sensors], dtype=int)

    def subtree_dynamics_joint(self, q, v, a, data=None) -> np.ndarray:
        """(S, 6) wrench needed to move each sensor's subtree, in its joint frame [N, N m].

        A sensor at its joint carries the joint's whole subtree: RNEA's internal wrench. A
        sensor inside a body carries that wrench minus the motion wrench of the body's part
        before the sensor (and of the subtrees hanging off that part).

        Args:
            data: a Pinocchio Data on which RNEA(q, v, a) without external forces and with this
                compensator's gravity has just run (reused instead of running it again).
        """
        if data is None:
            data = self.data
            pin.rnea(self.model, data, q, v, a)
        f = data.f.tolist()
        if not self._proximal:
            return np.array([f[j].vector for j in self._joint_list])
        forces = [f[j] for j in self._joint_list]
        for i, j, inertia, others in self._proximal:
            vj = data.v[j]
            w = forces[i] - inertia * data.a_gf[j] - inertia.vxiv(vj)
            for c in others:
                w -= data.liMi[c].act(f[c])
            forces[i] = w
        out = np.array([w.vector for w in forces])
        return out

    def external_subtree_joint(self, q, v, a, ft: np.ndarray, data=None) -> np.ndarray:
        """(S, 6) external wrench on each sensor's subtree, joint frame [N, N m]."""
        dyn = self.subtree_dynamics_joint(q, v, a, data)
        return dyn - (self.x_sensor_to_joint @ ft[..., None])[..., 0]

    def readings_from_external(self, q, v, a, f_ext_joint: np.ndarray) -> np.ndarray:
        """Inverse map: the (S, 6) readings that a given external subtree wrench would produce."""
        dyn = self.subtree_dynamics_joint(q, v, a)
        x_inv = np.linalg.inv(self.x_sensor_to_joint)
        return np.einsum("sij,sj->si", x_inv, dyn - f_ext_joint)
