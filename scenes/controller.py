"""Standing controller: joint PD around a posture plus contact-consistent gravity compensation.

Feed-forward (standing): with the feet assumed flat on the floor, pick the foot wrenches lambda
(12,) of least norm that hold the base still, ``Jc_base^T lambda = b_base`` (b = MuJoCo's bias
force, gravity + Coriolis), and command ``tau_ff = b_joints - Jc_joints^T lambda``. In fixed /
floating mode ``tau_ff = b_joints``.

Explicit PD on light joints diverges unless the gains respect the joint inertia: with M_ii the
diagonal of the mass matrix at the posture and w = 2 pi 10 Hz, ``kp <= w^2 M_ii`` and
``kd <= 2 w M_ii`` (facts note).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from .mjmodel import BuiltModel
from .robots import RobotSimData

MOTIONS = ("none", "wave", "squat")
GAIN_BOUND_HZ = 10.0
BALANCE_LIMIT = 0.12  # [m] largest pelvis shift
# bandwidth, dead band and filter time come from RobotSimData.balance


@dataclass(frozen=True, kw_only=True)
class MotionConfig:
    """Scripted motion on top of the posture.

    Attributes:
        kind: "none", "wave" (arms swing) or "squat" (slow knee bend, feet stay flat).
        amplitude: [rad] scale of the joint weights in ``RobotSimData``.
        frequency: [Hz].
        start: motion start [s]; the amplitude fades in over one period.
    """

    kind: str = "none"
    amplitude: float = 0.3
    frequency: float = 0.5
    start: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in MOTIONS:
            raise ValueError(f"unknown motion {self.kind!r}; valid choices: {', '.join(MOTIONS)}")


def bounded_gains(
    nominal: np.ndarray,
    nominal_d: np.ndarray,
    inertia: np.ndarray,
    inertia_free: np.ndarray,
    dt: float,
    hz: float = GAIN_BOUND_HZ,
) -> tuple[np.ndarray, np.ndarray]:
    """PD gains bounded by joint inertia.

    Two bounds: the bandwidth bound ``kp <= w^2 I``, ``kd <= 2 w I`` (w = 2 pi hz) on the inertia
    ``I`` the joint moves, and the explicit-integration bound ``kp <= I_free / dt^2``,
    ``kd <= I_free / dt`` on the inertia ``I_free`` of the distal side alone (a lifted foot).

    Args:
        nominal, nominal_d: (nj,) wanted kp [N m/rad], kd [N m s/rad].
        inertia: (nj,) inertia the joint moves in the stance [kg m^2].
        inertia_free: (nj,) mass-matrix diagonal M_ii [kg m^2].
        dt: integration step [s].
    """
    w = 2.0 * math.pi * hz
    kp = np.minimum(np.minimum(nominal, w * w * inertia), inertia_free / dt**2)
    kd = np.minimum(np.minimum(nominal_d, 2.0 * w * inertia), inertia_free / dt)
    return kp, kd


def stance_inertia(built: BuiltModel, data: mujoco.MjData, robot, feet) -> np.ndarray:
    """(nj,) inertia about each joint axis of the part that moves when the feet stay planted.

    For a joint on a leg that ends in a foot, that is everything on the base side of the joint
    (all robot bodies outside the joint's distal subtree); for other joints it is the distal
    subtree, i.e. the mass-matrix diagonal. Returns the larger of the two per joint.
    """
    m = built.model
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, data, full)
    out = np.diag(full)[built.dadr].copy()
    foot_bodies = {built.body[f] for f in feet}
    robot_bodies = set(built.body.values())
    for i, name in enumerate(robot.joint_names):
        jid = m.joint(name).id
        jb = int(m.jnt_bodyid[jid])
        subtree = {b for b in robot_bodies if _is_descendant(m, b, jb)}
        if not (subtree & foot_bodies):
            continue
        axis, anchor = data.xaxis[jid], data.xanchor[jid]
        total = 0.0
        for b in robot_bodies - subtree:
            if m.body_mass[b] <= 0.0:
                continue
            R = data.ximat[b].reshape(3, 3)
            a_body = R.T @ axis
            r = np.cross(data.xipos[b] - anchor, axis)
            total += float(a_body @ (m.body_inertia[b] * a_body)) + m.body_mass[b] * float(r @ r)
        out[i] = max(out[i], total)
    return out


def _is_descendant(m: mujoco.MjModel, body: int, ancestor: int) -> bool:
    while body > 0:
        if body == ancestor:
            return True
        body = int(m.body_parentid[body])
    return ancestor == 0


class StandingController:
    """Joint PD + contact-consistent gravity compensation, in MuJoCo coordinates.

    Torques are returned in ``robot.joint_names`` order (= actuator order).
    """

    def __init__(
        self,
        built: BuiltModel,
        data: mujoco.MjData,
        robot,
        sim_data: RobotSimData,
        *,
        mode: str,
        motion: MotionConfig,
        posture: np.ndarray,
        kp_scale: float = 1.0,
        balance: bool = True,
        torque_limits: bool = False,
    ) -> None:
        self.built = built
        self.mode = mode
        self.motion = motion
        self.posture = np.asarray(posture, dtype=float).copy()
        m = built.model
        nv_r = built.nv_robot
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, data, full)
        diag = np.diag(full)[built.dadr]
        stance = stance_inertia(built, data, robot, sim_data.feet) if mode == "standing" else diag
        kp0 = np.array([sim_data.gain_for(n)[0] for n in robot.joint_names]) * kp_scale
        kd0 = np.array([sim_data.gain_for(n)[1] for n in robot.joint_names]) * math.sqrt(kp_scale)
        self.kp, self.kd = bounded_gains(kp0, kd0, stance, diag, m.opt.timestep)
        self.inertia_diag = diag
        self.inertia_stance = stance
        self.wave = np.array([sim_data.arm_wave.get(n, 0.0) for n in robot.joint_names])
        self.squat = np.array([sim_data.squat.get(n, 0.0) for n in robot.joint_names])
        self.sites = [built.sole_sites[f] for f in sim_data.feet if f in built.sole_sites]
        self.contact_ff = mode == "standing" and len(self.sites) > 0
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self._jc = np.zeros((6 * len(self.sites), nv_r))
        self.nv_r = nv_r
        self.torque_limits = torque_limits
        self.balance = self.contact_ff and balance
        self.delta = np.zeros(2)  # pelvis offset over the feet [m], world x y
        self.balance_omega, self.balance_deadband, self.balance_filter = sim_data.balance
        self.delta_rate = np.zeros(2)
        self.disturbance = np.zeros(2)
        self._com_hist: list[tuple[float, float, float]] = []
        self._foot_bodies = np.array([built.model.site_bodyid[s_] for s_ in self.sites], dtype=int)
        self.shift = self._pelvis_shift_map(built, data, robot, sim_data) if self.balance else None
        self.dt = m.opt.timestep

    def _pelvis_shift_map(self, built, data, robot, sim_data) -> np.ndarray:
        """(nj, 2) joint change that moves the pelvis by (dx, dy) over planted feet.

        Solves each leg's 6x6 foot Jacobian (relative to the base) for a foot motion of
        (-dx, -dy, 0) with no rotation, linearised at the posture.
        """
        m = built.model
        out = np.zeros((robot.nj, 2))
        for foot in sim_data.feet:
            site = built.sole_sites[foot]
            mujoco.mj_jacSite(m, data, self._jacp, self._jacr, site)
            jac = np.vstack([self._jacp, self._jacr])
            cols = [i for i, d in enumerate(built.dadr) if np.any(jac[:, d] != 0.0)]
            cols = [i for i in cols if _on_path(m, robot.joint_names[i], built.body[foot])]
            sub = jac[:, built.dadr[cols]]
            rhs = np.zeros((6, 2))
            rhs[0, 0] = rhs[1, 1] = -1.0
            out[cols] = np.linalg.lstsq(sub, rhs, rcond=None)[0]
        return out

    def _update_balance(self, data: mujoco.MjData) -> None:
        """Shift the pelvis so the centre of pressure stays where it is at rest.

        Linear inverted pendulum: p = x - (z/g) x_dd + D, with p the CoP, x the CoM and D the CoP
        shift caused by external forces. D is measured from the foot wrenches and the CoM's own
        motion (so the controller's motion does not feed back), low-passed, and the pelvis is
        moved (critically damped) towards -D: the CoM goes where the push's moment is balanced.
        """
        x = data.subtree_com[self.built.base_body]
        hist = self._com_hist
        hist.append((float(x[0]), float(x[1]), float(x[2])))
        if len(hist) > 3:
            hist.pop(0)
        w6 = data.cfrc_ext[self._foot_bodies].sum(axis=0)
        tqx, tqy, fx, fy, fz = float(w6[0]), float(w6[1]), float(w6[3]), float(w6[4]), float(w6[5])
        if len(hist) < 3 or fz < 1.0:
            return
        (x0, y0, _), (x1, y1, z1), (x2, y2, _) = hist
        # cfrc_ext is from the previous tick, as is the centred acceleration
        rz = -z1
        cop_x = x1 + (rz * fx - tqy) / fz
        cop_y = y1 + (tqx + rz * fy) / fz
        dt = self.dt
        k = (z1 / 9.81) / (dt * dt)
        dist_x = cop_x - x1 + k * (x2 - 2.0 * x1 + x0)
        dist_y = cop_y - y1 + k * (y2 - 2.0 * y1 + y0)
        a = dt / (self.balance_filter + dt)
        dx, dy = self.disturbance
        dx += a * (dist_x - dx)
        dy += a * (dist_y - dy)
        self.disturbance[:] = (dx, dy)
        # dead band: at rest the estimate only carries modelling noise, which the shift would
        # otherwise amplify into a sway
        band = self.balance_deadband
        tx = -math.copysign(max(abs(dx) - band, 0.0), dx)
        ty = -math.copysign(max(abs(dy) - band, 0.0), dy)
        n = math.hypot(tx, ty)
        if n > BALANCE_LIMIT:
            tx, ty = tx * BALANCE_LIMIT / n, ty * BALANCE_LIMIT / n
        w = self.balance_omega
        px, py = self.delta
        vx, vy = self.delta_rate
        vx += dt * (w * w * (tx - px) - 2.0 * w * vx)
        vy += dt * (w * w * (ty - py) - 2.0 * w * vy)
        self.delta_rate[:] = (vx, vy)
        self.delta[:] = (px + dt * vx, py + dt * vy)

    def reference(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint position [rad] and velocity [rad/s] references at time ``t``."""
        mo = self.motion
        if mo.kind == "none" or t < mo.start:
            return self.posture, np.zeros_like(self.posture)
        s = t - mo.start
        w = 2.0 * math.pi * mo.frequency
        period = 1.0 / mo.frequency if mo.frequency > 0 else 0.0
        fade = min(1.0, s / period) if period > 0 else 1.0
        dfade = (1.0 / period) if (period > 0 and s < period) else 0.0
        if mo.kind == "wave":
            shape, dshape = math.sin(w * s), w * math.cos(w * s)
            weights = self.wave
        else:  # squat: 0 -> 1 -> 0, knees bend deeper
            shape, dshape = 0.5 * (1.0 - math.cos(w * s)), 0.5 * w * math.sin(w * s)
            weights = self.squat
        a = mo.amplitude * weights
        q = self.posture + a * fade * shape
        dq = a * (fade * dshape + dfade * shape)
        return q, dq

    def torques(self, data: mujoco.MjData, t: float) -> np.ndarray:
        """(nj,) joint torques [N m] for the current state (after ``mj_step1``)."""
        b = self.built
        q = data.qpos[b.qadr]
        dq = data.qvel[b.dadr]
        bias = data.qfrc_bias
        q_ref, dq_ref = self.reference(t)
        if self.balance:
            self._update_balance(data)
            q_ref = q_ref + self.shift @ self.delta
        tau = self.kp * (q_ref - q) + self.kd * (dq_ref - dq)
        if self.contact_ff:
            m = b.model
            jc = self._jc
            for i, site in enumerate(self.sites):
                mujoco.mj_jacSite(m, data, self._jacp, self._jacr, site)
                jc[6 * i : 6 * i + 3] = self._jacp[:, : self.nv_r]
                jc[6 * i + 3 : 6 * i + 6] = self._jacr[:, : self.nv_r]
            jb = jc[:, :6]
            lam = jb @ np.linalg.solve(jb.T @ jb, bias[:6])
            tau += bias[b.dadr] - jc[:, b.dadr].T @ lam
        else:
            tau += bias[b.dadr]
        if self.torque_limits:
            np.clip(tau, -b.effort, b.effort, out=tau)
        return tau


def _on_path(m: mujoco.MjModel, joint: str, body: int) -> bool:
    """Whether ``joint`` moves ``body`` (lies on its path to the root)."""
    jb = int(m.jnt_bodyid[m.joint(joint).id])
    return _is_descendant(m, body, jb)
