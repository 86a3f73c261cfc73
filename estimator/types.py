"""Measurements, configuration and results of the estimator (keyword-only dataclasses)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .checks import check_config, check_measurement
from .friction import Calibration

METHODS = ("jt", "ft", "auto")
_NAN3 = np.full(3, np.nan)
_NAN3.flags.writeable = False
_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False
ACCELERATION_SOURCES = ("observer", "finite_difference")


@dataclass(kw_only=True)
class Measurement:
    """One sample of what the robot's own sensors give.

    Built with a time that is not a real number or arrays that are not real-valued (complex,
    strings, None) it raises ``EstimatorError`` naming the field.

    Attributes:
        t: sample time [s]; each sample's must exceed the previous one's (``Estimator.step``
            skips a sample whose time repeats or goes back, ``valid=False`` with a message).
        q: (nq,) Pinocchio configuration: base position in world [m], base orientation as a
            world quaternion x y z w, joint positions [rad] in ``RobotModel.joint_names`` order.
        v: (nv,) Pinocchio LOCAL velocity: base linear velocity in the base frame [m/s], base
            angular velocity in the base frame [rad/s], joint velocities [rad/s].
        tau: (nj,) measured joint (motor) torques [N m] applied from this sample on.
        ft: (S, 6) F/T readings in ``RobotModel.sensors`` order: the wrench the parent side
            applies to the sensor's subtree, in the sensor frame, moment about the sensor
            origin [N, N m]. None when the robot has no sensors.
        accelerometer: (3,) specific force of the base origin in base axes, R^T (pdd - g)
            [m/s^2], over the interval from this sample to the next (an IMU at the base
            origin); None without one. Used only by ``EstimatorConfig.base_twist_filter_time``.
    """

    t: float
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    ft: np.ndarray | None = None
    accelerometer: np.ndarray | None = None

    def __post_init__(self) -> None:
        # a real t and real-valued arrays (shapes are checked against the robot by step)
        check_measurement(self)


@dataclass(frozen=True, kw_only=True)
class EstimatorConfig:
    """Estimator settings, checked when built: a wrong type, a non-finite value or one out of
    range raises ``EstimatorError`` naming the field (``estimator.checks``).

    Attributes:
        dt: sample time of the data [s].
        observer_gain: K_O of the momentum observer [1/s]; K_O * dt must be below 1.
        joint_threshold: detection threshold on each joint's external torque [N m] (scalar or
            (nj,)).
        base_force_threshold: threshold on the base's external force, base frame [N].
        base_moment_threshold: threshold on the base's external moment, base frame [N m].
        sensor_force_threshold: threshold on the norm of a segment's external force [N].
        sensor_moment_threshold: threshold on the norm of a segment's external moment about
            the sensor origin [N m].
        method: "jt" (joint torques only), "ft" (F/T segments; parts no sensor sees are left
            undetected), or "auto" (F/T where a sensor sees the part, joint torques elsewhere).
        known_contacts: URDF links of end effectors expected to touch the world (feet soles,
            hands). On the joint-torque path each one whose chain is active is estimated as a
            full 6D wrench at its end-effector point instead of being isolated.
        acceleration: source of the acceleration used for F/T load compensation.
            "finite_difference" (default): the velocity change over the last sample, exact for
            explicit-Euler data; the estimate then refers to the previous sample (1 dt late).
            "observer": the paper's qdd_hat = M^-1 (tau - n + r), current sample, but it inherits
            the observer's lag (a fast push on a limb leaks into that limb's F/T compensation).
        max_contacts: cap on the number of contacts the joint-torque path hypothesises.
        max_pure_moment_lever: a pushing force has no moment about its own line of action; an
            estimated wrench whose moment along the force, divided by the force's magnitude,
            exceeds this length [m] is not a single pushing force and is reported unisolated.
        gravity: gravity vector in the world frame [m/s^2].
        adaptive_thresholds: streaming only: raise each detection threshold to
            ``threshold_sigma`` times the measured noise of its signal plus its slow mean
            (learned while no collision is detected); the fixed thresholds stay the floor.
        threshold_sigma: noise multiple of the adaptive thresholds.
        threshold_mean_time: time constant of the slow mean of each signal [s].
        threshold_noise_time: time constant of the noise estimate [s].
        threshold_warmup: learning time at start during which every sample counts as noise
            [s]; keep the robot untouched meanwhile (the fixed thresholds apply).
        wrench_filter_time: streaming only: time constant of a first-order low-pass on the
            compensated F/T wrenches [s] (0 = off). Trades a lag of about this much for less
            noise from the F/T readings and the differentiated velocities.
        ft_delay: streaming only: samples by which the F/T readings lag the joint and base
            measurements (a sensor bus delay). The estimator holds q, v and tau back by as
            many samples, so both describe the same instant; estimates come that much later.
        rank_tolerance: singular values of a stacked contact Jacobian below this fraction of
            the largest count as zero (a near-singular hypothesis would amplify noise into huge
            opposite wrenches); it sets the rank in RD = 6 Nc - rank(J).
        base_twist_filter_time: time constant T of ``dynamics.BaseTwistFilter`` on the base
            twist before the observer differentiates it [s] (0 = off; with
            ``Measurement.accelerometer`` the linear part follows the accelerometer).
        calibration: joint friction and sensor offsets removed from tau and ft at the entry
            of each step (``estimator.friction.Calibration``; None = none).
        weighted_rows: streaming only: the joint-torque path's least-squares problems weight
            each generalized-force row by 1 / sigma, sigma its noise as the adaptive thresholds
            measure it (``NoiseTracker``; the nominal threshold / ``threshold_sigma`` without
            them): residuals then compare in units of noise (a diagonal generalized least
            squares: base rows carrying base-twist noise count for less). False = plain rows.
        isolation_window: streaming only: while a contact is detected, the joint-torque path
            isolates and identifies from the mean of the residual generalized force over up to
            this many seconds (0 = off: each sample alone); the window restarts when detection
            starts and whenever a row leaves the window mean by more than ``threshold_sigma``
            of its noise (the contact changed).
        best_guess_chi2: streaming only: when the joint-torque path reports a best guess with
            rival bodies, the guess goes to the body whose contact leaves the smallest residual
            in units of noise (chi-square), if it beats the chosen one by
            ``estimator.weighting.CHI2_MARGIN``; the contact stays a guess (not isolated), its
            rivals named. False = the search's choice (the body furthest out).
        noise_alarm_decimation: streaming only: under a noise-like permanent alarm (every
            sample in alarm for 0.2 s, the signals over threshold changing in half of them:
            thresholds below the noise) the full isolation runs every this many samples; the
            samples between report the last isolation's contacts, ``truncated`` and
            ``ambiguous`` (``estimator.alarm``). 0 or 1 = isolate every sample.
        stiction_band: streaming only, needs ``calibration``: the joint-torque path treats
            the friction of each joint at rest (|qd| below the calibration's smoothing
            velocity) as an unknown torque in [-c, c] (c its Coulomb term): the wrenches are
            identified with a dead-zone loss in units of noise (no cost inside the band, a
            small centring prior) and, with ``best_guess_chi2``, best guesses compare bodies
            by the misfit beyond the bands plus an Occam term (``estimator.stiction``). False
            = least squares as before.
        deepen_chi2: streaming only: the search also moves a contact from the body of the
            last joint over threshold into a quiet child body when the child's fit has a
            chi-square (residual in units of noise) lower by ``estimator.weighting.CHI2_MARGIN``
            (a quiet joint's torque can be many sigma and still below threshold). False = the
            plain-residual rule alone (half the residual, or a lower rank deficit).
    """

    dt: float = 1e-3
    observer_gain: float = 500.0
    joint_threshold: float | tuple[float, ...] = 0.5
    base_force_threshold: float = 2.0
    base_moment_threshold: float = 0.5
    sensor_force_threshold: float = 2.0
    sensor_moment_threshold: float = 0.5
    method: str = "auto"
    known_contacts: tuple[str, ...] = ()
    acceleration: str = "finite_difference"
    max_contacts: int = 8
    max_pure_moment_lever: float = 0.02
    adaptive_thresholds: bool = False
    threshold_sigma: float = 8.0
    threshold_mean_time: float = 0.5
    threshold_noise_time: float = 2.0
    threshold_warmup: float = 0.3
    rank_tolerance: float = 1e-3
    wrench_filter_time: float = 0.0
    ft_delay: int = 0
    base_twist_filter_time: float = 0.0
    calibration: Calibration | None = None

    def __post_init__(self) -> None:
        # every field's type, finiteness and range (EstimatorError naming the field); the
        # checks that need the robot are made when an Estimator is built
        check_config(self, METHODS, ACCELERATION_SOURCES)

    @classmethod
    def noisy_sensors(cls, **overrides) -> EstimatorConfig:
        """Settings for real, noisy sensors (measured in docs/evaluation, section 6).

        Adaptive thresholds (8 sigma of each signal's learned noise) and a 5 ms low-pass on the
        compensated F/T wrenches: with joint torque noise 0.5 N m, F/T 1 N / 0.05 N m and joint
        velocity 1e-3 rad/s this keeps TALOS standing free of false alarms and single pushes
        within millimetres and about 2 % of force, for about 5 ms of extra lag on the F/T path.
        """
        base = dict(adaptive_thresholds=True, threshold_sigma=8.0, wrench_filter_time=0.005)
        base.update(overrides)
        return cls(**base)

    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    # (session 9, the joint-torque path under noise: the defaults keep exact results)
    weighted_rows: bool = False
    isolation_window: float = 0.0
    best_guess_chi2: bool = False
    noise_alarm_decimation: int = 20
    # (session 10, static friction as a bounded unknown: off keeps exact results)
    stiction_band: bool = False
    # (session 11, the quiet child in units of noise: off keeps exact results)
    deepen_chi2: bool = False


@dataclass(kw_only=True)
class ContactEstimate:
    """One estimated contact.

    Attributes:
        link: URDF link of the contact (for an un-isolated contact, the first link of the body,
            or of the best guess's piece).
        point_world: (3,) contact point, world frame [m]: the isolated point, or with
            ``guess`` the best guess; nan when neither exists.
        wrench_world: (6,) force [N] and moment about ``point_world`` [N m], world axes.
        method: "jt" or "ft".
        kind: "collision" (isolated on the surface), "end_effector" (known contact point) or
            "unisolated" (detected, point not determined by the data).
        isolated: True when the data determine the point (on the collision surface, or a known
            end effector) and the wrench. An end effector's wrench is the resultant of
            everything touching its rigid body: a collision on the same rigid body (e.g. the
            palm of a loaded hand) is part of it and cannot be shown by joint torques or by the
            segment's F/T wrench.
        segment: sensor name that sees the contact, or "root".
        body_joint: Pinocchio joint id of the rigid body.
        line_point_world: (3,) a point of the force's line of action [m].
        line_direction_world: (3,) unit direction of the force.
        pure_moment: (3,) moment along the line the contact's force cannot explain [N m].
        guess: True when ``point_world`` is a best guess, not an isolation (then ``isolated``
            is False and the estimate is ambiguous): the entry point of the least-squares
            (minimum-norm) wrench's line of action into the hypothesised body, or the point of
            the line nearest to that body's geometry.
        spread: radius [m] around the guess of the region of points consistent with the data:
            the distance to the farthest rival explanation's point, or to the far side of the
            hypothesised bodies' bounding spheres; nan when unknown (and for isolations, 0).
        alternatives: URDF links (first links of rigid bodies) of rival explanations: other
            bodies whose pushing force explains the data as well.
    """

    link: str
    point_world: np.ndarray
    wrench_world: np.ndarray
    method: str
    kind: str
    isolated: bool
    segment: str
    body_joint: int
    line_point_world: np.ndarray = field(default_factory=lambda: _NAN3)
    line_direction_world: np.ndarray = field(default_factory=lambda: _NAN3)
    pure_moment: np.ndarray = field(default_factory=lambda: _ZERO3)
    guess: bool = False
    spread: float = math.nan
    alternatives: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.isolated and math.isnan(self.spread):
            self.spread = 0.0

    def to_json(self) -> dict:
        """JSON-ready dict."""
        return {
            "link": self.link,
            "point_world": [float(x) for x in self.point_world],
            "wrench_world": [float(x) for x in self.wrench_world],
            "method": self.method,
            "kind": self.kind,
            "isolated": bool(self.isolated),
            "segment": self.segment,
            "guess": bool(self.guess),
            "spread": float(self.spread),
            "alternatives": list(self.alternatives),
        }


@dataclass(kw_only=True)
class Estimate:
    """Everything the estimator concludes from one sample (or one static case).

    Attributes:
        t: sample time [s].
        valid: False when the sample was rejected (non-finite input); nothing else is meaningful.
        detected: any contact detected (joints, base or sensor segments).
        contacts: estimated contacts (isolated or not).
        detected_links: URDF links of the contacts, in ``contacts`` order.
        rank_deficit: the rank deficit of the data's explanation space, summed over the
            joint-torque path and the F/T segments that needed one: with C the chosen contact
            set, RD(C) = 6 Nc - rank(J_C) (the paper's); where the estimate is ambiguous, the
            largest RD(C + b) over the bodies b that the other explanations bring in (a rival
            body, a contact hidden below the thresholds, the second contact a moment along a
            line of action needs). C + b carries two different explanations, so its RD is at
            least 1: an ambiguous estimate whose rivals each have full rank does not report 0.
            It is not the true set's RD (unknown to the estimator); with every contact isolated
            it is RD(C), which is then the true set's.
        ambiguous: True when the data do not determine every contact: RD > 0, another body
            explains the data as well (a rival, named in ``message`` and in the contact's
            ``alternatives``), a wrench is not a single pushing force, a line of action missed
            every body it could come from, the contact wrenches cancel far beyond the data's
            scale, or the search was truncated; the affected contacts are marked not isolated
            (best guesses where one exists).
        tau_ext: (nv,) observer output, external generalized force, Pinocchio convention [N, N m].
        tau_residual: (nv,) tau_ext minus the generalized force of the wrenches every top-level
            sensor sees (exact on the base and the joints no sensor carries).
        joint_active: (nj,) joints over threshold in the residual used for detection.
        base_active: base over threshold.
        chains_active: chain name -> detected.
        segment_wrench_sensor: (S, 6) external wrench on each sensor's segment in the sensor's
            frame (force [N], moment about the sensor origin [N m]), rows in
            ``RobotModel.sensors`` order. ``segment_wrench_world`` (a property) gives the same
            wrenches in world axes, still about each sensor origin.
        sensor_motion_world: (S, 6, 6) motion action matrices of the sensor frames in the world,
            ``[[R, skew(p) R], [0, R]]`` (R: sensor axes in world axes, p: sensor origin,
            world [m]), at the sample's configuration.
        segment_active: (S,) bool, segment over threshold.
        qdd_hat: (nv,) acceleration estimate used for load compensation.
        segment_force_norm: (S,) norm of each segment's external force [N].
        segment_moment_norm: (S,) norm of each segment's external moment [N m].
        message: human-readable note (why invalid or ambiguous; names the rival bodies).
        truncated: the joint-torque hypothesis search hit its budget
            (``estimator.isolation.SEARCH_BUDGET`` fits per path) before it finished; the
            estimate is then also ambiguous.
    """

    t: float
    valid: bool = True
    detected: bool = False
    contacts: list[ContactEstimate] = field(default_factory=list)
    detected_links: list[str] = field(default_factory=list)
    rank_deficit: int = 0
    ambiguous: bool = False
    tau_ext: np.ndarray | None = None
    tau_residual: np.ndarray | None = None
    joint_active: np.ndarray | None = None
    base_active: bool = False
    chains_active: dict[str, bool] = field(default_factory=dict)
    segment_wrench_sensor: np.ndarray | None = None
    sensor_motion_world: np.ndarray | None = None
    segment_active: np.ndarray | None = None
    qdd_hat: np.ndarray | None = None
    segment_force_norm: np.ndarray | None = None
    segment_moment_norm: np.ndarray | None = None
    message: str = ""
    truncated: bool = False

    @property
    def segment_wrench_world(self) -> np.ndarray | None:
        """(S, 6) ``segment_wrench_sensor`` in world axes (force [N], moment about each sensor
        origin [N m]); None when the estimate has no segment wrenches."""
        w, x = self.segment_wrench_sensor, self.sensor_motion_world
        if w is None or x is None:
            return None
        n = len(w)
        # rotate force and moment alike: R of each sensor against its (2, 3) halves
        return np.matvec(x[:, None, :3, :3], w.reshape(n, 2, 3)).reshape(n, 6)

    def to_json(self) -> dict:
        """JSON-ready dict (the isolate/replay output format)."""
        return {
            "t": float(self.t),
            "valid": bool(self.valid),
            "detected": bool(self.detected),
            "contacts": [c.to_json() for c in self.contacts],
            "detected_links": list(self.detected_links),
            "rank_deficit": int(self.rank_deficit),
            "ambiguous": bool(self.ambiguous),
            "message": self.message,
            "truncated": bool(self.truncated),
        }
