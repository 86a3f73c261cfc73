"""The estimator: streaming (``Estimator.step``) and static (``isolate_static``) entries."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pinocchio as pin

from .alarm import AlarmMonitor
from .dynamics import BaseTwistFilter, LoadCompensator, MomentumObserver
from .errors import EstimatorError, unknown_name
from .friction import Calibration
from .guard import StepGuard, finite, recover
from .isolation import Candidate, Isolator
from .model import RobotModel
from .stiction import rest_band
from .types import ACCELERATION_SOURCES, METHODS, Estimate, EstimatorConfig, Measurement
from .weighting import (
    ResidualWindow,
    band_identify,
    best_guesses,
    row_sigma_floor,
    row_sigma_isolation,
    weighted_rows,
)


def _check_config(robot: RobotModel, config: EstimatorConfig) -> None:
    if config.method not in METHODS:
        raise unknown_name("method", config.method, METHODS)
    if config.acceleration not in ACCELERATION_SOURCES:
        raise unknown_name("acceleration source", config.acceleration, ACCELERATION_SOURCES)
    if not (np.isfinite(config.dt) and config.dt > 0):
        raise EstimatorError(f"dt must be a positive number of seconds, got {config.dt!r}")
    if not (np.isfinite(config.observer_gain) and config.observer_gain > 0):
        raise EstimatorError(f"observer_gain must be positive [1/s], got {config.observer_gain!r}")
    if config.observer_gain * config.dt >= 1.0:
        raise EstimatorError(
            f"observer_gain * dt = {config.observer_gain * config.dt:.3g} must be below 1 "
            "(the discrete observer would be unstable)"
        )
    thr = np.asarray(config.joint_threshold, dtype=float)
    if thr.ndim not in (0, 1) or (thr.ndim == 1 and thr.shape != (robot.nj,)):
        raise EstimatorError(
            f"joint_threshold must be a scalar or have shape ({robot.nj},), got {thr.shape}"
        )
    values = [
        *np.atleast_1d(thr),
        config.base_force_threshold,
        config.base_moment_threshold,
        config.sensor_force_threshold,
        config.sensor_moment_threshold,
    ]
    if not all(np.isfinite(x) and x >= 0 for x in values):
        raise EstimatorError("detection thresholds must be finite and non-negative")
    if not (isinstance(config.ft_delay, (int, np.integer)) and 0 <= config.ft_delay <= 1000):
        raise EstimatorError(
            f"ft_delay must be a whole number of samples in [0, 1000], got {config.ft_delay!r}"
        )
    for link in config.known_contacts:
        if not robot.has_link(link):
            raise unknown_name("link in known_contacts", link, robot.link_names)
    if not (math.isfinite(config.base_twist_filter_time) and config.base_twist_filter_time >= 0):
        raise EstimatorError("base_twist_filter_time must be a finite number of seconds >= 0")
    if not isinstance(config.weighted_rows, (bool, np.bool_)):
        raise EstimatorError(f"weighted_rows must be True or False, got {config.weighted_rows!r}")
    if not isinstance(config.best_guess_chi2, (bool, np.bool_)):
        raise EstimatorError(
            f"best_guess_chi2 must be True or False, got {config.best_guess_chi2!r}"
        )
    d = config.noise_alarm_decimation
    if isinstance(d, bool) or not (isinstance(d, (int, np.integer)) and 0 <= d <= 10_000):
        raise EstimatorError(
            f"noise_alarm_decimation must be a whole number of samples in [0, 10000], got {d!r}"
        )
    w = config.isolation_window
    if isinstance(w, (bool, str)) or not (
        isinstance(w, (int, float, np.floating, np.integer)) and math.isfinite(w) and w >= 0
    ):
        raise EstimatorError(f"isolation_window must be a finite number of seconds >= 0, got {w!r}")
    if not isinstance(config.deepen_chi2, (bool, np.bool_)):
        raise EstimatorError(f"deepen_chi2 must be True or False, got {config.deepen_chi2!r}")
    if not isinstance(config.stiction_band, (bool, np.bool_)):
        raise EstimatorError(f"stiction_band must be True or False, got {config.stiction_band!r}")
    if config.stiction_band and config.calibration is None:
        raise EstimatorError(
            "stiction_band needs a calibration: its Coulomb terms are the friction band "
            "(EstimatorConfig.calibration)"
        )
    if config.calibration is not None:
        if not isinstance(config.calibration, Calibration):
            raise EstimatorError("calibration must be an estimator.friction.Calibration or None")
        config.calibration.check(robot)


class _Analyser:
    """Compensation, exclusion, detection, isolation and identification for one sample."""

    def __init__(self, robot: RobotModel, config: EstimatorConfig) -> None:
        _check_config(robot, config)
        self.robot = robot
        self.config = config
        self.iso = Isolator(robot, config)
        self.comp = LoadCompensator(robot, gravity=config.gravity) if robot.sensors else None
        self.seg_matrix = self.comp.segment_matrix if self.comp else None
        self.split = self.comp.split if self.comp else None  # Alg. 1's RNEA, also the observer's
        self.use_ft = config.method in ("ft", "auto") and bool(robot.sensors)
        self.sensor_joints = [s.joint_id for s in robot.sensors]
        self.top = np.array([s.index for s in robot.top_sensors], dtype=int)
        self.root_links = frozenset(
            link for link, seg in robot.link_segment.items() if seg == "root"
        )
        self.nj = robot.nj
        self.sensed_segments = frozenset(s.name for s in robot.sensors)
        n_s = len(robot.sensors)
        # (S, 2) thresholds of each segment's force and moment norms; the two columns are views
        self.seg_threshold = np.empty((n_s, 2))
        self.seg_threshold[:, 0] = config.sensor_force_threshold
        self.seg_threshold[:, 1] = config.sensor_moment_threshold
        self.seg_force_threshold = self.seg_threshold[:, 0]
        self.seg_moment_threshold = self.seg_threshold[:, 1]
        self.chain_names = list(robot.chains)
        self.chain_index = np.zeros(robot.model.njoints, dtype=int)
        for j, name in robot.joint_chain.items():
            self.chain_index[j] = self.chain_names.index(name)
        self.chain_index_list = self.chain_index.tolist()
        index = {s.name: s.index for s in robot.sensors}
        self.children = [[index[c] for c in s.children] for s in robot.sensors]
        self.n_sensors = len(robot.sensors)
        self.known_sensor = [self.iso.known_segments.get(s.name) for s in robot.sensors]
        # (nv, 2 + chains): the rows whose detection flags the parts no sensor sees (column 0),
        # the base (column 1) and each chain (columns 2 on): one boolean product per sample
        joint_rows = np.arange(6, robot.nv)
        self.row_flags = np.zeros((robot.nv, 2 + len(self.chain_names)), dtype=bool)
        self.row_flags[self.iso.root_rows, 0] = True
        self.row_flags[:6, 1] = True
        self.row_flags[joint_rows, 2 + self.chain_index[self.iso.row_joint]] = True
        # (nv, S): 1 where velocity coordinate k moves the body of top sensor s
        self.top_mix = np.zeros((robot.nv, len(robot.sensors)))
        for i in self.top:
            self.top_mix[:, i] = self.iso.support_mask(self.sensor_joints[i])
        # streaming under noise (estimator.weighting; set by Estimator): the window over a
        # push and each row's noise [N, N m] for the weighted rows (None = off)
        self.window: ResidualWindow | None = None
        self.row_sigma: np.ndarray | None = None
        self.weighted = False
        self.isolating = True  # False: detection only (estimator.alarm decides)
        # (nv,) error of each row that no average removes [N, N m]: static friction
        self.row_bias = np.zeros(robot.nv)
        if config.calibration is not None:
            self.row_bias[6:] = config.calibration.coulomb / math.sqrt(3.0)
        self.sigma_floor = row_sigma_floor(self.iso.nominal_row_threshold, config.threshold_sigma)
        # (nv,) friction band of each row this sample (estimator.stiction; None = off)
        self.band: np.ndarray | None = np.zeros(robot.nv) if config.stiction_band else None

    def _joint_torque_path(self, tau_res: np.ndarray, over: np.ndarray, rows, joints, *args, **kw):
        """``Isolator.joint_torque_path`` on the windowed and weighted residual (when set), its
        best guesses re-chosen by their weighted residuals (``best_guess_chi2``)."""
        iso, sigma = self.iso, self.row_sigma
        if self.window is not None:
            tau_res = self.window(tau_res, bool(over.any()), sigma)
        if sigma is None:
            return iso.joint_torque_path(tau_res, rows, joints, *args, **kw)
        n = len(self.window) if self.window is not None else 1
        scale = 1.0 / row_sigma_isolation(sigma, n, self.row_bias)
        if self.config.deepen_chi2:  # the search's quiet-child rule in units of noise
            iso.deepen_sigma = np.ones_like(scale) if self.weighted else 1.0 / scale
        try:
            with weighted_rows(iso, scale, self.weighted):
                res = iso.joint_torque_path(
                    tau_res * (scale if self.weighted else 1.0), rows, joints, *args, **kw
                )
        finally:
            iso.deepen_sigma = None
        band = self.band
        # with the band: the noise alone (the band is the friction), on the plain rows
        sigma_n = None if band is None else row_sigma_isolation(sigma, n, np.zeros_like(sigma))
        if self.config.best_guess_chi2 and res.ambiguous:
            allowed = args[0] if args else None
            if sigma_n is not None:  # the band-aware cost (estimator.stiction)
                best_guesses(iso, res, tau_res, rows, joints, allowed, band, sigma_n)
            else:
                with weighted_rows(iso, scale, True):
                    best_guesses(iso, res, tau_res * scale, rows, joints, allowed)
        if sigma_n is not None:
            band_identify(iso, res.contacts, tau_res, rows, band, sigma_n)
        return res

    def detect_segments(self, wrench_sensor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per segment: (S, 2) norms of force [N] and moment about the sensor [N m], and (S,)
        over threshold."""
        norms = np.sqrt((wrench_sensor * wrench_sensor) @ _BLOCK_SUMS)
        over = norms > self.seg_threshold
        return norms, over[:, 0] | over[:, 1]

    def detect_rows(self, tau_res: np.ndarray) -> np.ndarray:
        """(nv,) bool: generalized-force rows over threshold."""
        return np.abs(tau_res) > self.iso.row_threshold

    def analyse(
        self, t, q, v, qdd, tau_ext, ft, lag=None, dynamics_ready=False, smooth=None
    ) -> Estimate:
        """One sample. ``lag`` filters the F/T wrenches like the observer filters tau_ext.

        The observer output is the external generalized force passed through a first-order
        filter; the F/T wrenches are instantaneous. Before F/T wrenches are subtracted from (or
        compared with) observer torques they go through the same filter (``lag``), so both sides
        carry the same lag. Sensor detection and single-contact F/T isolation use the
        instantaneous wrenches. ``dynamics_ready``: the sensor-joint model's RNEA has just run at
        (q, v, qdd) (the observer's, shared).
        """
        robot, cfg, iso = self.robot, self.config, self.iso
        iso.update_kinematics(q)
        if self.band is not None:  # joints at rest this sample (contract: |qd| < v_s)
            c = cfg.calibration
            self.band[6:] = rest_band(c.coulomb, v[6:], c.smoothing_velocity)
        contacts = []
        tau_res = tau_ext
        seg_rd, seg_amb, seg_msgs = 0, False, []
        truncated = False
        seg_sensor = x_motion = norms = on_all = None
        use_ft = self.use_ft and (ft is not None or cfg.method == "ft")
        if use_ft:
            if ft is None:
                raise EstimatorError(
                    f"method {cfg.method!r} needs F/T readings for sensors "
                    f"{[s.name for s in robot.sensors]}"
                )
            if not dynamics_ready:
                self.split.rnea(q, v, qdd)
            # subtree wrenches about the world origin and the sensor frames' motion action
            # matrices (S, 6, 6): [[R, skew(p) R], [0, R]]
            w_d, x_motion = self.split.external_subtree_world(ft)
            # the observer-matched copy must not carry the extra smoothing lag
            w_d_lag = w_d if lag is None else lag(w_d)
            if smooth is not None:
                w_d = smooth(w_d)
            seg_matrix = self.seg_matrix
            w_seg = seg_matrix @ w_d  # world origin
            # generalized force of the top sensors' wrenches: column k of the world Jacobian
            # against the wrench of the top sensor whose body k moves (row-wise dot products)
            tau_res = tau_ext - np.vecdot(iso.J_T, self.top_mix @ w_d_lag)
            # in the sensor frames, moment about the sensor origin: X^T w (norms as in any axes)
            seg_sensor = np.vecmat(w_seg, x_motion)
            norms, on_all = self.detect_segments(seg_sensor)
            w_seg_lag = None
            for i in on_all.nonzero()[0].tolist() if self.isolating else ():
                s = robot.sensors[i]
                known = self.known_sensor[i]
                if known is not None and not iso.segment_joints[s.name]:
                    # (a foot: no joint inside the segment could show a second contact)
                    contacts.append(iso.known_contact(s.name, known, w_seg[i]))
                    continue
                if w_seg_lag is None:
                    w_seg_lag = seg_matrix @ w_d_lag
                children = [(robot.sensors[c].joint_id, w_d_lag[c]) for c in self.children[i]]
                if known is not None:
                    # a known end effector takes the segment's wrench, unless the joints inside
                    # the segment (a gripper's) show a load that its body cannot produce
                    ee = iso.known_contact(s.name, known, w_seg[i])
                    inner_tau = iso.segment_internal(s.name, tau_ext, children)[0]
                    if not iso.segment_consistent(s.name, known.joint, w_seg_lag[i], inner_tau):
                        ee.isolated = False
                        seg_amb = True
                        seg_rd += iso.end_effector_deficit(s.name, known)  # (rank's hook)
                        seg_msgs.append(
                            f"joint torques inside segment {s.name} disagree with the known "
                            f"end effector {known.link} alone (a contact beyond its body, e.g. "
                            "on a gripper finger?): its wrench is not determined"
                        )
                    contacts.append(ee)
                    continue
                if cfg.method == "ft":
                    # the paper's F/T path: one contact per segment; the joint torques inside
                    # the segment only check that assumption
                    single = iso.ft_segment_contact(s.name, w_seg[i])
                    if single.guess:
                        seg_amb = True
                        seg_msgs.append(_not_pushing(s.name, single))
                    elif single.isolated and not iso.segment_consistent(
                        s.name,
                        single.body_joint,
                        w_seg_lag[i],
                        iso.segment_internal(s.name, tau_ext, children)[0],
                    ):
                        seg_amb = True
                        seg_msgs.append(
                            f"joint torques inside segment {s.name} disagree with a single "
                            "contact (several contacts? use method 'auto'); the F/T contact "
                            "is a best guess"
                        )
                        _as_guess(single)
                    contacts.append(single)
                    continue
                inner_tau, inner_active = iso.segment_internal(s.name, tau_ext, children)
                leaves = iso.leaves(inner_active)
                hint = leaves[0] if len(leaves) == 1 else (s.joint_id if not leaves else None)
                single = iso.ft_segment_contact(
                    s.name,
                    w_seg[i],
                    body_hint=hint,
                    active=inner_active,
                    internal_tau=inner_tau,
                )
                if (
                    len(leaves) <= 1
                    and single.isolated
                    and iso.segment_consistent(s.name, single.body_joint, w_seg_lag[i], inner_tau)
                ):
                    contacts.append(single)
                    continue
                # several contacts in the segment? its wrench plus its internal joint torques
                res = iso.segment_path(s.name, w_seg_lag[i], tau_ext, children)
                truncated = truncated or res.truncated
                found, rd_s, amb_s, msg_s = res.contacts, res.rank_deficit, res.ambiguous, ""
                separated = not amb_s and all(c.isolated for c in found)
                if separated and len(found) <= 1 and single.isolated:
                    found = [single]  # one contact after all: the instantaneous F/T estimate
                elif not separated:
                    amb_s = True
                    notes_s = [res.message] if res.message else []
                    if single.guess:
                        notes_s.insert(0, _not_pushing(s.name, single))
                    if single.isolated or single.guess:
                        # the joint torques disagree with one contact but do not separate
                        # several (or lag behind a fast transient): the F/T contact is shown
                        # as a best guess, the segment path's bodies as its rivals
                        _as_guess(single)
                        rivals = [c for c in found if c.body_joint != single.body_joint]
                        single.alternatives = tuple(c.link for c in rivals)
                        spread = [
                            float(np.linalg.norm(c.point_world - single.point_world))
                            for c in rivals
                            if np.all(np.isfinite(c.point_world))
                        ]
                        if spread:
                            single.spread = max(spread)
                        found = [single]
                        notes_s.append(
                            f"segment {s.name}: joint torques disagree with one contact but do "
                            f"not separate several (rank deficit {rd_s}); the F/T contact is "
                            "a best guess"
                        )
                    msg_s = "; ".join(notes_s)
                contacts.extend(found)
                seg_rd += rd_s
                seg_amb = seg_amb or amb_s
                if msg_s:
                    seg_msgs.append(msg_s)
        over = self.detect_rows(tau_res)
        # (boolean products: any row of the root parts, of the base, of each chain)
        root_on, base_on, *on = (over @ self.row_flags).tolist()
        res = None
        if not self.isolating:  # (estimator.alarm: a sample between full isolations)
            jt, rd, amb, msg = [], 0, False, ""
        elif cfg.method == "jt" or not use_ft:
            res = self._joint_torque_path(
                tau_res, over, iso.all_rows, iso.body_joint_set, None, "root"
            )
        elif cfg.method == "auto" and not root_on:
            jt, rd, amb, msg = [], 0, False, ""  # nothing on the parts no sensor sees
        elif cfg.method == "auto":
            res = self._joint_torque_path(
                tau_res,
                over,
                iso.root_rows,
                iso.root_joint_set,
                self.root_links,
                "root",
                skip_segments=self.sensed_segments,
            )
        else:  # ft: the parts no sensor sees are detected but not isolated
            jt, rd, amb, msg = [], 0, False, ""
            if iso.base_active(tau_res) or iso.active_joints(tau_res, iso.root_joint_set):
                jt = [iso.unisolated(_root_candidate(robot), tau_res[:6] * np.nan, "ft", "root")]
                msg = "contact on a part no F/T sensor sees (use method 'auto' or 'jt')"
        if res is not None:
            jt, rd, amb, msg = res.contacts, res.rank_deficit, res.ambiguous, res.message
            truncated = truncated or res.truncated
            if amb:
                # where rival contact sets explain the joint torques as well, a known end
                # effector's wrench depends on which one is true: not determined either
                for c in jt:
                    if c.kind == "end_effector":
                        c.isolated = False
        contacts.extend(jt)
        notes = [msg, *seg_msgs] if msg else seg_msgs  # (segment messages are never empty)
        chain_of = self.chain_index_list
        links = []
        unisolated = False
        for c in contacts:
            on[chain_of[c.body_joint]] = True
            links.append(c.link)
            if not c.isolated:
                unisolated = True
                if c.segment != "root" and c.kind == "unisolated" and not c.guess:
                    notes.append(f"segment {c.segment}: the line of action meets no surface")
        return Estimate(
            t=t,
            detected=bool(contacts),
            contacts=contacts,
            detected_links=links,
            rank_deficit=rd + seg_rd,
            ambiguous=amb or seg_amb or unisolated,
            tau_ext=tau_ext,
            tau_residual=tau_res,
            joint_active=over[6:],
            base_active=base_on,
            chains_active=dict(zip(self.chain_names, on, strict=True)),
            segment_wrench_sensor=seg_sensor,
            sensor_motion_world=x_motion,
            segment_active=on_all,
            qdd_hat=qdd,
            segment_force_norm=None if norms is None else norms[:, 0],
            segment_moment_norm=None if norms is None else norms[:, 1],
            message="; ".join(notes),
            truncated=truncated,
        )


# (6, 2): sums the squares of a wrench's force and moment parts
_BLOCK_SUMS = np.kron(np.eye(2), np.ones((3, 1)))


def _as_between_isolations(est: Estimate, last: Estimate, decimation: int) -> None:
    """A sample under a noise-like alarm that skipped isolation (``estimator.alarm``): the
    last full isolation's contacts, flagged."""
    est.contacts = list(last.contacts)
    est.detected_links = list(last.detected_links)
    est.detected = bool(est.contacts) or est.detected or bool(est.joint_active.any())
    est.rank_deficit = last.rank_deficit
    est.ambiguous = est.truncated = True
    est.message = (
        "noise-like permanent alarm (the signals over threshold change nearly every sample: "
        "thresholds below the noise?): isolation runs every "
        f"{decimation} samples; these contacts are those of t = {last.t:.4f} s"
    )


def _as_guess(c) -> None:
    """Demote an isolated contact to a best guess (contract: guess=True, isolated=False)."""
    c.isolated, c.guess, c.kind = False, True, "unisolated"
    c.spread = float("nan")


def _not_pushing(segment: str, c) -> str:
    """Why a segment's F/T contact is a best guess: a moment along its line of action, or a
    line that meets no surface of the segment."""
    f = float(np.linalg.norm(c.wrench_world[:3]))
    lever = float(np.linalg.norm(c.pure_moment)) / f if f > 0 else float("inf")
    if not np.all(np.isfinite(c.line_direction_world)) or lever == 0.0:
        return (
            f"segment {segment}: the line of action meets no surface; the point is a best "
            "guess (the nearest point of the segment's bodies)"
        )
    return (
        f"segment {segment}: its wrench is not a single pushing force (moment along its line "
        f"of action {lever:.3g} m x |f|); the point is a best guess"
    )


def _root_candidate(robot):
    return Candidate(joint=1, kind="free", link=robot.joint_first_link(1))


def _as_vector(name: str, x, n: int) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise EstimatorError(f"{name} must have shape ({n},), got {a.shape}")
    return a


def _as_ft(robot: RobotModel, ft) -> np.ndarray | None:
    s = len(robot.sensors)
    if ft is None:
        return None if s == 0 else None
    a = np.asarray(ft, dtype=float)
    if a.shape != (s, 6):
        raise EstimatorError(
            f"ft must have shape ({s}, 6) for sensors {[x.name for x in robot.sensors]}, "
            f"got {a.shape}"
        )
    return a


class NoiseTracker:
    """Thresholds that follow the measured noise of the detection signals.

    Signals: the residual generalized force rows and each segment's force and moment norms.
    For each it keeps an exponentially weighted mean (time constant ``threshold_mean_time``)
    and the mean square deviation from it (``threshold_noise_time``). During the first
    ``threshold_warmup`` seconds every sample is learned; afterwards only samples within the
    current threshold are, so a contact (an outlier that persists) is never learned as noise
    while slow drifts (sway, model error) are. The threshold is
    ``max(nominal, threshold_sigma * rms deviation + |mean|)``. Segments of known end
    effectors (feet on the ground) keep their nominal thresholds.
    """

    def __init__(self, analyser: _Analyser, config: EstimatorConfig) -> None:
        self.a = analyser
        self.k = float(config.threshold_sigma)
        self.alpha_mean = min(1.0, config.dt / config.threshold_mean_time)
        self.alpha_var = min(1.0, config.dt / config.threshold_noise_time)
        self.warmup = max(1, int(round(config.threshold_warmup / config.dt)))
        self.rows_nominal = analyser.iso.nominal_row_threshold.copy()
        self.f_nominal = analyser.seg_force_threshold.copy()
        self.m_nominal = analyser.seg_moment_threshold.copy()
        ns = len(self.f_nominal)
        fixed = np.array(
            [s.name in analyser.iso.known_segments for s in analyser.robot.sensors], dtype=bool
        )
        self.adapt = np.concatenate([np.ones(len(self.rows_nominal), dtype=bool), ~fixed, ~fixed])
        self.nominal = np.concatenate([self.rows_nominal, self.f_nominal, self.m_nominal])
        self._adapt_gain = self.k * self.adapt  # 0 where a signal keeps its nominal threshold
        self._adapt_mask = self.adapt.astype(float)
        self.mean = None
        self.var = np.zeros(len(self.nominal))
        self.samples = 0
        self._ns = ns
        self._thr = self.nominal.copy()

    def thresholds(self) -> np.ndarray:
        """Current thresholds of all signals (rows, segment forces, segment moments)."""
        return self._thr.copy()

    def restore_nominal(self) -> None:
        """Put the nominal thresholds back into the analyser (what it started with)."""
        self._thr = self.nominal.copy()
        self._write()

    def _write(self) -> None:
        nr, ns = len(self.rows_nominal), self._ns
        thr = self._thr
        self.a.iso.row_threshold[:] = thr[:nr]
        if ns:
            self.a.seg_force_threshold[:] = thr[nr : nr + ns]
            self.a.seg_moment_threshold[:] = thr[nr + ns :]

    def _update_thresholds(self) -> None:
        # max(nominal, k * rms + |mean|) where adapting, the nominal value elsewhere (nominal
        # thresholds are positive, so a zero level leaves them)
        level = self._adapt_gain * np.sqrt(self.var)
        level += self._adapt_mask * np.abs(self.mean)
        self._thr = np.maximum(self.nominal, level)

    def update(self, est: Estimate) -> None:
        """Learn from one estimate's signals; then set the thresholds for the next sample."""
        if not est.valid or est.tau_residual is None:
            return
        ns = self._ns
        if ns and est.segment_force_norm is not None:
            x = np.abs(
                np.concatenate([est.tau_residual, est.segment_force_norm, est.segment_moment_norm])
            )
        else:  # no segment signals this sample (method "jt"): learn the rows only
            x = np.concatenate([np.abs(est.tau_residual), self.f_nominal * 0, self.m_nominal * 0])
        if self.mean is None:
            self.mean = x.copy()
        dev = x - self.mean
        if self.samples < self.warmup:
            # plain running averages while learning: unbiased after a few samples
            n = self.samples + 1
            self.mean += dev / n
            self.var += (dev * (x - self.mean) - self.var) / n
        else:
            learn = np.abs(dev) <= self._thr - np.abs(self.mean)
            self.mean += learn * (self.alpha_mean * dev)
            self.var += learn * (self.alpha_var * (dev * dev - self.var))
        self.samples += 1
        self._update_thresholds()
        self._write()
        if self.a.row_sigma is not None:  # (estimator.weighting) each row's measured noise
            nr = len(self.rows_nominal)
            np.maximum(np.sqrt(self.var[:nr]), self.a.sigma_floor, out=self.a.row_sigma)


class Estimator:
    """Streaming estimator: feed one ``Measurement`` per sample, get an ``Estimate``.

    Example:
        >>> robot = load_robot("talos", sensors="paper")
        >>> est = Estimator(robot, EstimatorConfig(dt=1e-3, observer_gain=500.0))
        >>> estimate = est.step(Measurement(t=0.0, q=q, v=v, tau=tau, ft=ft))
    """

    def __init__(self, robot: RobotModel, config: EstimatorConfig | None = None) -> None:
        self.robot = robot
        self.config = config or EstimatorConfig()
        self._analyser = _Analyser(robot, self.config)
        self.observer = MomentumObserver(robot, self.config.observer_gain, self.config.dt)
        self._aba_data = robot.model.createData()
        self._model = self._analyser.comp.model if self._analyser.comp else robot.model.copy()
        self._model.gravity = pin.Motion(np.r_[np.asarray(self.config.gravity), np.zeros(3)])
        self.observer.model = self._model
        self.observer.data = self._model.createData()
        split = self._analyser.split
        self._share_rnea = split is not None and self.config.acceleration != "observer"
        if self._share_rnea:
            # the sensor-joint model's RNEA is the observer's RNEA plus every sensor's subtree
            # wrench: run once, used by both
            self.observer.inverse_dynamics = split.rnea
        self._prev: Measurement | None = None
        self._k_dt = self.config.observer_gain * self.config.dt
        self._observer_acceleration = self.config.acceleration == "observer"
        self._smoothing = self.config.wrench_filter_time > 0
        self._lag_state = None
        self._lag_prev = None
        self._smooth_state: np.ndarray | None = None
        n_buf = robot.nq + 2 * robot.nv + 6 * len(robot.sensors)
        self._buffers = (np.zeros(n_buf), np.zeros(n_buf))
        cuts = np.cumsum([robot.nq, robot.nv, robot.nv])
        self._views = tuple(tuple(np.split(b, cuts)) for b in self._buffers)
        self._ft_views = tuple(v[3].reshape(-1, 6) for v in self._views)
        self._shapes = ((robot.nq,), (robot.nv,), (robot.nj,))
        self._ft_shape = (len(robot.sensors), 6)
        self._current = 0
        self._ones = np.ones(n_buf)
        self._held = deque() if self.config.ft_delay > 0 else None
        self.noise = (
            NoiseTracker(self._analyser, self.config) if self.config.adaptive_thresholds else None
        )
        self._setup_weighting()
        self._alarm = AlarmMonitor(self.config.dt, self.config.noise_alarm_decimation)
        self._guard = StepGuard(robot)  # estimator/guard.py: times, magnitudes, poisoned states
        t_b = self.config.base_twist_filter_time
        self._base_filter = (
            BaseTwistFilter(t_b, self.config.dt, self.config.gravity) if t_b else None
        )

    def _setup_weighting(self) -> None:
        """The window and the row noise of ``estimator.weighting`` (when configured)."""
        cfg, a = self.config, self._analyser
        a.window = None
        if cfg.isolation_window > 0:
            a.window = ResidualWindow(
                int(round(cfg.isolation_window / cfg.dt)), cfg.threshold_sigma
            )
        a.weighted = cfg.weighted_rows
        on = (
            cfg.weighted_rows
            or cfg.isolation_window > 0
            or cfg.best_guess_chi2
            or cfg.stiction_band
            or cfg.deepen_chi2
        )
        # each row's noise: measured by the NoiseTracker (adaptive thresholds), else the floor
        a.row_sigma = a.sigma_floor.copy() if on else None

    def reset(self) -> None:
        """Start over as a new estimator would (e.g. after the robot was repositioned):
        observer, filters, delayed samples and adaptive thresholds."""
        self.observer.reset()
        if self._base_filter is not None:
            self._base_filter.reset()
        self._prev = None
        self._lag_state = None
        self._lag_prev = None
        self._smooth_state = None
        if self._held is not None:
            self._held.clear()
        if self.noise is not None:
            self.noise.restore_nominal()
            self.noise = NoiseTracker(self._analyser, self.config)
        self._setup_weighting()
        self._alarm = AlarmMonitor(self.config.dt, self.config.noise_alarm_decimation)

    def _smooth(self, w: np.ndarray) -> np.ndarray:
        """First-order low-pass of the compensated F/T subtree wrenches (noise reduction)."""
        alpha = min(1.0, self.config.dt / self.config.wrench_filter_time)
        if self._smooth_state is None:
            self._smooth_state = w.copy()
        else:
            self._smooth_state += alpha * (w - self._smooth_state)
        return self._smooth_state.copy()

    def _lag(self, w: np.ndarray) -> np.ndarray:
        """The observer's discrete filter applied to the (S, 6) F/T subtree wrenches."""
        k_dt = self._k_dt
        if self._lag_state is None:
            self._lag_state = np.zeros_like(w)
            self._lag_prev = np.zeros_like(w)
        if self._observer_acceleration:
            # r_k filters tau_ext up to sample k-1: use the previous sample's wrenches
            self._lag_state = self._lag_state + k_dt * (self._lag_prev - self._lag_state)
            self._lag_prev = w.copy()
        else:
            self._lag_state = self._lag_state + k_dt * (w - self._lag_state)
        return self._lag_state

    def step(self, m: Measurement) -> Estimate:
        """Process one sample.

        Raises:
            EstimatorError: on wrong shapes (a programming error). Non-finite values do not
                raise: the estimate comes back with ``valid=False`` and the observer keeps its
                state for the next sample.
        """
        robot = self.robot
        q_in = np.asarray(m.q, dtype=float)
        v_in = np.asarray(m.v, dtype=float)
        tau_in = np.asarray(m.tau, dtype=float)
        ft_in = m.ft
        if ft_in is not None:
            ft_in = np.asarray(ft_in, dtype=float)
        if (q_in.shape, v_in.shape, tau_in.shape) != self._shapes or (
            ft_in is not None and ft_in.shape != self._ft_shape
        ):
            # (the checks name the first wrong shape)
            _as_vector("q", q_in, robot.nq)
            _as_vector("v", v_in, robot.nv)
            _as_vector("tau", tau_in, robot.nj)
            _as_ft(robot, ft_in)
        t = float(m.t)
        if self.config.calibration is not None:  # friction and offsets (estimator.friction)
            tau_in, ft_in = self.config.calibration.correct(v_in[6:], tau_in, ft_in)
        if self._base_filter is not None:
            v_in = self._base_filter(t, q_in, v_in, m.accelerometer)
        if self._held is not None:
            # F/T readings lag: pair them with the joint samples of the same instant
            self._held.append((t, q_in.copy(), v_in.copy(), tau_in.copy()))
            if len(self._held) <= self.config.ft_delay:
                return Estimate(t=t, valid=False, message="waiting for the delayed F/T readings")
            t, q_in, v_in, tau_in = self._held.popleft()
        # the sample is copied into one of two buffers: the observer keeps the previous
        # sample's arrays without copying, and the other buffer holds them until the next one
        buf = self._buffers[self._current]
        q, v, tau_full, _ = self._views[self._current]
        q[:] = q_in
        v[:] = v_in
        tau_full[6:] = tau_in
        ft = None
        if ft_in is not None:
            ft = self._ft_views[self._current]
            ft[:] = ft_in
        quat = q[3:7]
        if not (
            math.isfinite(t) and math.isfinite(buf @ self._ones) and abs(quat @ quat - 1.0) < 2e-3
        ):
            return Estimate(
                t=t,
                valid=False,
                message="non-finite or non-normalised measurement; sample skipped",
            )
        rejected = self._guard.reject(self.observer, t, buf)  # guard: time, magnitude
        if rejected is not None:
            return rejected
        self._current ^= 1  # accepted: the next sample goes into the other buffer
        # a new array each sample (the observer never writes into the one it returned)
        r = self.observer.update(t, q, v, tau_full, owned=True)
        if not finite(r):  # guard: a poisoned observer state is reset
            return recover(self, t, "the momentum observer")
        alarm = self._alarm
        full = self._analyser.isolating = alarm.isolate_now()
        if self._observer_acceleration:
            qdd = pin.aba(self._model, self._aba_data, q, v, tau_full + r)
            est = self._analyser.analyse(
                t,
                q,
                v,
                qdd,
                r,
                ft,
                lag=self._lag,
                smooth=self._smooth if self._smoothing else None,
            )
        else:
            prev = self._prev
            self._prev = (t, q, v, ft)
            if prev is None:
                return Estimate(t=t, valid=False, message="first sample: no acceleration yet")
            qdd = self.observer.last_acceleration
            # the observer just ran RNEA(q_prev, v_prev, qdd): reuse its internal wrenches
            est = self._analyser.analyse(
                prev[0],
                prev[1],
                prev[2],
                qdd,
                r,
                prev[3],
                lag=self._lag,
                dynamics_ready=self._share_rnea,
                smooth=self._smooth if self._smoothing else None,
            )
        self._analyser.isolating = True
        alarm.update(est, full)
        if not full:
            _as_between_isolations(est, alarm.last_full, alarm.decimation)
        if self.noise is not None:
            self.noise.update(est)
        return self._guard.checked(self, est)  # guard: nothing non-finite stays


def isolate_static(
    robot: RobotModel,
    q: np.ndarray,
    tau_ext: np.ndarray,
    ft: np.ndarray | None = None,
    config: EstimatorConfig | None = None,
) -> Estimate:
    """Detect, isolate and identify contacts from one static case.

    Args:
        q: (nq,) configuration.
        tau_ext: (nv,) external generalized force, Pinocchio convention [N, N m].
        ft: (S, 6) F/T readings of the robot at rest (v = 0, a = 0) under ``config.gravity``.
    """
    config = config or EstimatorConfig()
    analyser = _Analyser(robot, config)
    return StaticIsolator(robot, config, analyser)(q, tau_ext, ft)


class StaticIsolator:
    """``isolate_static`` with the precomputation kept, for many cases."""

    def __init__(self, robot: RobotModel, config: EstimatorConfig | None = None, analyser=None):
        self.robot = robot
        self.config = config or EstimatorConfig()
        self._analyser = analyser or _Analyser(robot, self.config)
        # the cases are unrelated: no line of action to carry over from the one before
        self._analyser.iso.coherent = False
        self._zero = np.zeros(robot.nv)

    def __call__(self, q, tau_ext, ft=None) -> Estimate:
        robot = self.robot
        q = _as_vector("q", q, robot.nq)
        tau_ext = _as_vector("tau_ext", tau_ext, robot.nv)
        ft = _as_ft(robot, ft)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(tau_ext))) or (
            ft is not None and not np.all(np.isfinite(ft))
        ):
            raise EstimatorError("q, tau_ext and ft must be finite")
        return self._analyser.analyse(0.0, q, self._zero, self._zero, tau_ext, ft)

    def true_rank_deficit(self, q: np.ndarray, links) -> int:
        """RD of the joint-torque problem posed by contacts on the given URDF links.

        For method "jt" every contact counts; otherwise only contacts on parts no F/T sensor
        sees (the others are measured directly) on the base and unsensed joints' rows.
        """
        robot, iso = self.robot, self._analyser.iso
        links = list(links)
        # one 6D block per contact: two contacts on one rigid body are never separable
        if self.config.method == "jt" or not robot.sensors:
            bodies = [robot.link_joint_id(x) for x in links]
            return iso.rank_deficit(q, bodies)
        by_segment: dict[str, list[int]] = {}
        for x in links:
            by_segment.setdefault(robot.link_segment[x], []).append(robot.link_joint_id(x))
        total = 0
        for seg, bodies in by_segment.items():
            if seg == "root":
                total += iso.rank_deficit(q, sorted(bodies), iso.root_rows)
            elif self.config.method == "auto" and seg not in iso.known_segments:
                rows = np.r_[np.arange(6), [iso.vidx[j] for j in iso.segment_joints[seg]]]
                total += iso.rank_deficit(q, sorted(bodies), rows.astype(int))
            elif len(bodies) > 1:
                total += 6 * (len(bodies) - 1)  # one wrench per segment on the pure F/T path
        return total
