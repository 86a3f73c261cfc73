"""Per-robot simulation data: feet, standing posture and nominal PD gains.

The estimator's ``RobotModel`` knows kinematics, inertia, geometry and sensors. What only a
simulation needs lives here: which links stand on the floor, the posture the controller holds and
how stiff each joint group is before the joint-inertia bound (see ``controller.bounded_gains``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import pinocchio as pin


@dataclass(frozen=True, kw_only=True)
class RobotSimData:
    """Simulation-side data of one robot.

    Attributes:
        feet: URDF links that stand on the floor (each gets a sole box), left first.
        posture: joint name -> position [rad] held by the controller; joints not listed hold 0.
        gains: (regex on the joint name, kp [N m/rad], kd [N m s/rad]); first match wins.
        arm_wave: joint name -> amplitude weight for the "wave" motion.
        squat: joint name -> weight for the "squat" motion (hip, knee, ankle pitch).
        balance: (pelvis-shift bandwidth [rad/s], CoP dead band [m], CoP filter time [s]) of
            the standing balance, tuned per robot on the push tests.
    """

    feet: tuple[str, ...]
    posture: dict[str, float]
    gains: tuple[tuple[str, float, float], ...]
    arm_wave: dict[str, float]
    squat: dict[str, float]
    balance: tuple[float, float, float] = (25.0, 0.03, 0.01)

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
        return RobotSimData(
            feet=("leg_left_6_link", "leg_right_6_link"),
            posture=_talos_posture(robot),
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
            balance=(40.0, 0.02, 0.005),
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
        )
    return RobotSimData(feet=(), posture={}, gains=(), arm_wave={}, squat={})
