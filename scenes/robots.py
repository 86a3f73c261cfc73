"""Per-robot simulation data: feet, standing posture and nominal PD gains.

The estimator's ``RobotModel`` knows kinematics, inertia, geometry and sensors. What only a
simulation needs lives here: which links stand on the floor, the posture the controller holds and
how stiff each joint group is before the joint-inertia bound (see ``controller.bounded_gains``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin


@dataclass(frozen=True, kw_only=True)
class BalanceParams:
    """Gains of the standing balance (see ``controller.StandingController``).

    Attributes:
        dcm_gain: [1/s] rate at which the (augmented) capture point returns to rest.
        trunk_omega: [rad/s] bandwidth of the trunk pitch reference (critically damped).
        trunk_limit: [rad] largest trunk pitch of the hip strategy.
        cop_margin: fraction of the support's half-length (x) the balance puts the CoP in.
        sole_margin: fraction of each sole the ankle-torque limit keeps the foot's CoP in.
        ankle_limit: clamp the ankle torques to what the soles can carry (feet stay flat).
        ankle_floor: [N m] ankle torque always allowed (a lightly loaded foot keeps its pose).
        indi_gain: share of the measured centroidal-acceleration error corrected per tick.
        windup_shift: [m] largest lead of the pelvis-shift reference over the robot.
        windup_pitch: [rad] largest lead of the trunk-pitch reference over the robot.
        filter_time: [s] low-pass time of the measured disturbances.
        lateral_omega: [rad/s] bandwidth of the lateral pelvis lean.
        lateral_deadband: [m] lateral CoP shift below which the pelvis does not lean.
        task_limit: (3,) largest pelvis shift x, y [m] and trunk pitch [rad].
    """

    dcm_gain: float = 3.0
    trunk_omega: float = 8.0
    trunk_limit: float = 0.3
    cop_margin: float = 0.95
    sole_margin: float = 0.98
    ankle_limit: bool = True
    ankle_floor: float = 3.0
    indi_gain: float = 0.1
    windup_shift: float = 0.01
    windup_pitch: float = 0.05
    filter_time: float = 0.01
    lateral_omega: float = 25.0
    lateral_deadband: float = 0.03
    task_limit: tuple[float, float, float] = (0.12, 0.12, 0.6)


@dataclass(frozen=True, kw_only=True)
class RobotSimData:
    """Simulation-side data of one robot.

    Attributes:
        feet: URDF links that stand on the floor (each gets a sole box), left first.
        posture: joint name -> position [rad] held by the controller; joints not listed hold 0.
        gains: (regex on the joint name, kp [N m/rad], kd [N m s/rad]); first match wins.
        arm_wave: joint name -> amplitude weight for the "wave" motion.
        squat: joint name -> weight for the "squat" motion (hip, knee, ankle pitch).
        balance: gains of the standing balance, tuned per robot on the push tests.
        trunk_pitch: joint name -> rad per rad of pelvis pitch in the hip strategy's trunk
            pitch (waist / torso pitch joints: the chest bends further than the pelvis).
    """

    feet: tuple[str, ...]
    posture: dict[str, float]
    gains: tuple[tuple[str, float, float], ...]
    arm_wave: dict[str, float]
    squat: dict[str, float]
    balance: BalanceParams = BalanceParams()
    trunk_pitch: dict[str, float] = field(default_factory=dict)

    def gain_for(self, joint: str) -> tuple[float, float]:
        """Nominal (kp, kd) of a joint before the inertia bound."""
        for pattern, kp, kd in self.gains:
            if re.search(pattern, joint):
                return kp, kd
        return 100.0, 2.0


def _talos_posture(robot) -> dict[str, float]:
    """TALOS's ``half_sitting`` configuration from the SRDF shipped with example-robot-data."""
    srdf = Path(robot.urdf_path).parent.parent / "srdf" / "talos.srdf"
    model = pin.Model(robot.model)
    pin.loadReferenceConfigurations(model, str(srdf), False)
    q = model.referenceConfigurations["half_sitting"]
    return {robot.joint_names[i]: float(q[7 + i]) for i in range(robot.nj)}


def centred_posture(robot, posture: dict[str, float], feet: tuple[str, ...]) -> dict[str, float]:
    """The posture with the pelvis moved over the feet until the COM is above the soles' centre.

    The pelvis keeps its orientation and the feet stay flat: each leg is solved (damped Newton
    on its joints) for its foot moved by the same horizontal offset relative to the pelvis.
    The sole rectangles are those the MuJoCo model puts under the feet. A forward or backward
    push then finds the same margin to the toes as to the heels.
    """
    from .mjmodel import _foot_bottom

    model = robot.model
    data = model.createData()
    q = pin.neutral(model)
    for i, name in enumerate(robot.joint_names):
        q[7 + i] = posture.get(name, 0.0)
    frames, soles, cols = [], [], []
    for foot in feet:
        fid = robot.link_frame_id(foot)
        lo, hi, zmin = _foot_bottom(robot, foot)
        frames.append(fid)
        soles.append(np.r_[0.5 * (lo + hi), zmin])
        joint = model.frames[fid].parentJoint
        idx = [model.joints[j].idx_v for j in model.supports[joint] if j > 1]
        cols.append(np.array(idx))
    pin.framesForwardKinematics(model, data, q)
    targets = [data.oMf[f].copy() for f in frames]
    offset = np.zeros(3)
    for _ in range(8):
        pin.framesForwardKinematics(model, data, q)
        com = pin.centerOfMass(model, data, q)
        centre = np.mean([data.oMf[f].act(s) for f, s in zip(frames, soles, strict=True)], axis=0)
        err = com[:2] - centre[:2]
        if np.linalg.norm(err) < 1e-5:
            break
        offset[:2] += err
        for fid, target, idx in zip(frames, targets, cols, strict=True):
            goal = pin.SE3(target.rotation, target.translation + offset)
            for _ in range(30):
                pin.framesForwardKinematics(model, data, q)
                e = pin.log6(data.oMf[fid].actInv(goal)).vector
                if np.linalg.norm(e) < 1e-10:
                    break
                jac = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)[:, idx]
                dv = np.zeros(model.nv)
                dv[idx] = np.linalg.lstsq(jac, e, rcond=None)[0]
                q = pin.integrate(model, q, dv)
    return {robot.joint_names[i]: float(q[7 + i]) for i in range(robot.nj)}


_TALOS_GAINS = (
    (r"^leg_", 2000.0, 20.0),
    (r"^torso_", 2000.0, 20.0),
    (r"^arm_.*_[1-4]_joint$", 600.0, 6.0),
    (r"^arm_", 100.0, 1.0),
    (r"^head_", 100.0, 1.0),
    (r"^gripper_", 5.0, 0.05),
)

_G1_POSTURE = {
    "left_hip_pitch_joint": -0.30,
    "right_hip_pitch_joint": -0.30,
    "left_knee_joint": 0.60,
    "right_knee_joint": 0.60,
    "left_ankle_pitch_joint": -0.30,
    "right_ankle_pitch_joint": -0.30,
    "left_shoulder_pitch_joint": 0.20,
    "right_shoulder_pitch_joint": 0.20,
    "left_shoulder_roll_joint": 0.25,
    "right_shoulder_roll_joint": -0.25,
    "left_elbow_joint": 0.90,
    "right_elbow_joint": 0.90,
}

_G1_GAINS = (
    (r"(hip|knee|ankle)", 500.0, 10.0),
    (r"^waist_", 500.0, 10.0),
    (r"shoulder|elbow", 150.0, 3.0),
    (r"wrist", 30.0, 0.6),
)


def sim_data_for(robot) -> RobotSimData:
    """Simulation data for an estimator ``RobotModel`` (built-ins: talos, g1; else generic)."""
    if robot.name == "talos":
        feet = ("leg_left_6_link", "leg_right_6_link")
        return RobotSimData(
            feet=feet,
            posture=centred_posture(robot, _talos_posture(robot), feet),
            gains=_TALOS_GAINS,
            arm_wave={
                "arm_left_1_joint": 0.6,
                "arm_left_4_joint": -0.8,
                "arm_right_1_joint": -0.6,
                "arm_right_4_joint": -0.8,
            },
            squat={
                "leg_left_3_joint": -1.0,
                "leg_left_4_joint": 2.0,
                "leg_left_5_joint": -1.0,
                "leg_right_3_joint": -1.0,
                "leg_right_4_joint": 2.0,
                "leg_right_5_joint": -1.0,
            },
            balance=BalanceParams(filter_time=0.005, lateral_omega=40.0, lateral_deadband=0.02),
            trunk_pitch={"torso_2_joint": 2.0},
        )
    if robot.name == "g1":
        return RobotSimData(
            feet=("left_ankle_roll_link", "right_ankle_roll_link"),
            posture=dict(_G1_POSTURE),
            gains=_G1_GAINS,
            arm_wave={
                "left_shoulder_pitch_joint": -0.6,
                "left_elbow_joint": 0.6,
                "right_shoulder_pitch_joint": -0.6,
                "right_elbow_joint": 0.6,
            },
            squat={
                "left_hip_pitch_joint": -1.0,
                "left_knee_joint": 2.0,
                "left_ankle_pitch_joint": -1.0,
                "right_hip_pitch_joint": -1.0,
                "right_knee_joint": 2.0,
                "right_ankle_pitch_joint": -1.0,
            },
            trunk_pitch={"waist_pitch_joint": 1.0},
        )
    return RobotSimData(feet=(), posture={}, gains=(), arm_wave={}, squat={})
