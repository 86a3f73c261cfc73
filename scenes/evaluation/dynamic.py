"""Simulated runs for the evaluation: pushes on a MuJoCo humanoid, several estimators per run.

One run simulates one trajectory (pushes, noise, model error) and feeds the same measurement
stream to every estimator variant, so variants are compared on identical data. Noise is the
simulation's ``scenes.NoiseConfig`` (F/T force and moment, base twist and joint velocities
separately), seeded by the run's seed.

Scoring follows ``estimator.scoring`` (matching by rigid body then nearest point, scored samples,
delays, false alarms: the rules are in its module docstring). The evaluation's choices:
expected contacts are the links standing on the floor; scored samples start ``RunSpec.settle``
after the onset; false alarms count after ``RunSpec.warmup``. Report names: ``seen_after_ms`` is
the scorer's release delay, ``position_error_median_m`` / ``force_error_median`` its medians,
``*_smoothed`` the errors of its moving average over ``SMOOTH_TICKS`` scored matches.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from estimator.scoring import EventTruth, RunScorer
from scenes.bridge import ChannelNoise, NoiseConfig

SETTLE_S = 0.02  # [s] after onset before a tick is scored (the observer has converged to e^-10)
GRACE_S = 0.05  # [s] after a push during which alarms are not false alarms
WEAK = 0.2  # ticks below this fraction of the peak force are not scored
ISOLATION_TOL_M = 0.01
SMOOTH_TICKS = 10  # moving-average window of the smoothed error figures [ticks]

# the noise figures of the realistic runs: joint torques 0.5 N m, F/T 1 N / 0.05 N m, joint
# velocities 1e-3 rad/s; encoders and the base twist clean
REALISTIC = NoiseConfig(
    tau=ChannelNoise(std=0.5),
    ft_force=ChannelNoise(std=1.0),
    ft_torque=ChannelNoise(std=0.05),
    v=ChannelNoise(std=1e-3),
    base_twist=ChannelNoise(),
)


@dataclass(frozen=True, kw_only=True)
class PushSpec:
    """A push (or pull) on a link.

    Attributes:
        link: URDF link.
        direction: (3,) world direction the push approaches the surface from (into the link); the
            point is where a line along it through the link's geometry centre enters the link,
            and it must be the first robot surface along that line (else the push is skipped and
            reported in ``setup_errors``).
        magnitude: peak force [N].
        start / duration: [s].
        profile: "step" or "half_sine" (``scenes.pushes`` profiles).
        pull: True applies the force away from the surface (-direction) at the same point.
        moment: (3,) extra moment [N m] at the point, world axes, scaled with the profile.
    """

    link: str
    direction: tuple[float, float, float]
    magnitude: float
    start: float
    duration: float = 0.4
    profile: str = "step"
    pull: bool = False
    moment: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, kw_only=True)
class RunSpec:
    """One simulated run.

    Attributes:
        variants: (name, EstimatorConfig overrides) per estimator fed with the run's data.
        noise: measurement corruption (its seed is replaced by ``seed``).
        mass_error: relative std of the link masses in the estimator's model.
        com_error: std of each centre-of-mass coordinate in the estimator's model [m].
        friction: Coulomb friction loss of every joint in MuJoCo [N m] (unmodelled).
        warmup: false alarms are counted after this time [s].
        record: keep per-tick series of the first push (for plots).
        settle: ticks are scored from this long after a push's onset [s].
    """

    robot: str = "talos"
    mode: str = "standing"
    layout: str = "paper"
    dt: float = 1e-3
    seed: int = 0
    duration: float = 1.0
    pushes: tuple[PushSpec, ...] = ()
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    variants: tuple[tuple[str, dict], ...] = (("jt", {"method": "jt"}), ("ft", {}))
    mass_error: float = 0.0
    com_error: float = 0.0
    friction: float = 0.0
    warmup: float = 0.3
    record: bool = False
    settle: float = SETTLE_S
    sim_noise: object = None  # a scenes.NoiseConfig the simulation applies (instead of noise)
    sim_friction: object = None  # a scenes.friction.JointFriction


_ROBOTS: dict = {}
# (position [m], force) targets of section 7 per robot: beyond them an isolated tick is silent
SILENT_TARGETS = {"talos": (0.02, 0.05), "g1": (0.03, 0.08)}


def cached_robot(name: str, layout: str):
    """``load_robot(name, sensors=layout)``, loaded once per worker process (loading the
    collision meshes costs more than a short run; the model is read-only for its users)."""
    from estimator import load_robot

    key = (name, layout)
    if key not in _ROBOTS:
        _ROBOTS[key] = load_robot(name, sensors=layout)
    return _ROBOTS[key]


def perturbed_robot(robot, mass_error: float, com_error: float, seed: int):
    """A copy of ``robot`` whose body masses / centres of mass are randomly perturbed.

    Every body's mass is scaled by ``1 + mass_error * N(0, 1)`` (rotational inertia about the
    centre of mass scaled alike) and its centre of mass shifted by ``com_error * N(0, I3)``.
    """
    import pinocchio as pin

    rng = np.random.default_rng(seed)
    model = robot.model.copy()
    for j in range(1, model.njoints):
        inertia = model.inertias[j]
        if inertia.mass <= 0:
            continue
        scale = max(0.2, 1.0 + mass_error * rng.standard_normal())
        lever = inertia.lever + com_error * rng.standard_normal(3)
        model.inertias[j] = pin.Inertia(inertia.mass * scale, lever, inertia.inertia * scale)
    return robot.with_model(model)


class _VariantLog:
    """One variant's scorer (``estimator.scoring.RunScorer``), timing and recorded series."""

    def __init__(self, name: str, scorer) -> None:
        self.name = name
        self.scorer = scorer
        self.wall = 0.0
        self.series: dict[str, list] = {
            "t": [],
            "f_true": [],
            "f_est": [],
            "alarm": [],
            "isolated": [],
        }


def _push_name(i: int) -> str:
    return f"eval_push{i}"


def run(spec: RunSpec) -> dict:
    """Simulate ``spec`` and score every variant; returns a JSON-ready dict."""
    from estimator import Estimator, EstimatorConfig
    from scenes.pushes import Push
    from scenes.simulation import SimConfig, Simulation

    wall0 = time.perf_counter()
    robot = cached_robot(spec.robot, spec.layout)
    sim = Simulation(
        SimConfig(
            robot=spec.robot,
            mode=spec.mode,
            sensors=spec.layout,
            dt=spec.dt,
            seed=spec.seed,
            noise=spec.sim_noise if spec.sim_noise is not None else spec.noise,
            friction=spec.sim_friction,
        ),
        robot=robot,
    )
    if spec.friction > 0:
        sim.model.dof_frictionloss[np.asarray(sim.built.dadr)] = spec.friction
        sim.reset()
    # the jt path ignores F/T readings; it runs on the same model loaded without sensors,
    # because with sensors its adaptive thresholds never update (the noise tracker waits for
    # segment signals that method "jt" does not compute)
    jt_robot = cached_robot(spec.robot, "none")
    est_robot = robot
    if spec.mass_error or spec.com_error:
        est_robot = perturbed_robot(robot, spec.mass_error, spec.com_error, 7_000 + spec.seed)
        jt_robot = perturbed_robot(jt_robot, spec.mass_error, spec.com_error, 7_000 + spec.seed)
    floor_links: set[str] = set()
    if spec.mode == "standing":
        for foot in sim.sim_data.feet:
            floor_links |= set(robot.link_descendants(foot))
    base_cfg: dict = {"known_contacts": robot.feet if spec.mode == "standing" else ()}
    if spec.mode == "floating":
        base_cfg["gravity"] = (0.0, 0.0, 0.0)
    estimators = []
    for _, over in spec.variants:
        cfg = EstimatorConfig(dt=spec.dt, **{**base_cfg, **over})
        jt = cfg.method == "jt"
        estimators.append((Estimator(jt_robot if jt else est_robot, cfg), jt))
    names = [_push_name(i) for i in range(len(spec.pushes))]
    logs = [_VariantLog(name, event_scorer(spec, floor_links)) for name, _ in spec.variants]

    pending = list(enumerate(spec.pushes))
    setup_errors = []
    history: list[tuple[float, list]] = []
    n = int(round(spec.duration / spec.dt))
    fallen_at = None
    for _ in range(n):
        t_next = sim.time
        while pending and pending[0][1].start <= t_next + 1e-9:
            i, p = pending.pop(0)
            d = np.asarray(p.direction, dtype=float)
            d = d / np.linalg.norm(d)
            try:
                point = sim.surface_point(p.link, d)
            except ValueError as exc:
                setup_errors.append(f"push {i} on {p.link}: {exc}")
                continue
            hit, _ = sim.ray_cast(point - 2.0 * d, d)
            if hit != p.link:
                # a pusher coming along d would touch another link first: not a possible push
                setup_errors.append(f"push {i} on {p.link}: the approach is blocked by {hit}")
                continue
            force = (-1.0 if p.pull else 1.0) * p.magnitude * d
            sim.add_push(
                Push(
                    link=p.link,
                    point_world=tuple(point),
                    force_world=tuple(force),
                    profile=p.profile,
                    start=p.start,
                    duration=p.duration,
                    name=_push_name(i),
                    moment_world=p.moment,
                )
            )
        sim.step()
        if sim.fallen and fallen_at is None:
            fallen_at = float(sim.time)
        m = sim.measurement()  # with the run's noise
        truth = [
            EventTruth(
                name=c.source,
                link=c.link,
                body=robot.link_joint_id(c.link),
                point_world=np.asarray(c.point_world, dtype=float),
                force_world=np.asarray(c.wrench_world[:3], dtype=float),
            )
            for c in sim.truth().contacts
            if c.kind == "push" and c.source in names
        ]
        history.append((m.t, truth))
        if len(history) > 4:
            history.pop(0)
        for (est, jt), log in zip(estimators, logs, strict=True):
            w0 = time.perf_counter()
            e = est.step(
                type(m)(
                    t=m.t,
                    q=m.q.copy(),
                    v=m.v.copy(),
                    tau=m.tau.copy(),
                    ft=None if m.ft is None or jt else m.ft.copy(),
                    accelerometer=m.accelerometer,
                )
            )
            log.wall += time.perf_counter() - w0
            if not e.valid:
                continue
            t_est = float(e.t)
            act = next((a for th, a in reversed(history) if abs(th - t_est) < 0.5 * spec.dt), [])
            _score_tick(log, e, t_est, m.t, act, record=spec.record)
        if sim.diverged:
            break
    out = {
        "spec": _spec_json(spec),
        "setup_errors": setup_errors,
        "fallen_at_s": fallen_at,
        "wall_time_s": time.perf_counter() - wall0,
        "variants": {log.name: _variant_report(log, spec) for log in logs},
    }
    return out


def event_scorer(spec: RunSpec, floor_links) -> RunScorer:
    """The ``estimator.scoring.RunScorer`` of one variant of a run (the run's pushes declared)."""
    return RunScorer(
        expected_links=floor_links,
        events=[_push_name(i) for i in range(len(spec.pushes))],
        settle_s=spec.settle,
        weak_fraction=WEAK,
        grace_s=GRACE_S,
        warmup_s=spec.warmup,
        isolation_tol_m=ISOLATION_TOL_M,
        smooth_ticks=SMOOTH_TICKS,
    )


def _score_tick(log: _VariantLog, e, t_est: float, t_now: float, truth, record: bool) -> None:
    """Score one valid estimate of sample ``t_est`` (available at ``t_now``) against the truth
    of that sample; with ``record``, append the first push's series."""
    matches = log.scorer.tick(t_est, t_now, truth, e.contacts)
    if not record:
        return
    first = next((m for m in matches if m.truth.name == _push_name(0)), None)
    unexpected = [c for c in e.contacts if c.link not in log.scorer.expected_links]
    s = log.series
    s["t"].append(t_est)
    s["f_true"].append(0.0 if first is None else float(np.linalg.norm(first.truth.force_world)))
    if first is None:
        s["f_est"].append(_strongest(unexpected))
    else:
        s["f_est"].append(0.0 if first.contact is None else first.force_est_n)
    s["alarm"].append(bool(unexpected))
    s["isolated"].append(
        first is not None and first.isolated and first.position_error_m <= ISOLATION_TOL_M
    )


def _strongest(contacts) -> float:
    return max((float(np.linalg.norm(c.wrench_world[:3])) for c in contacts), default=0.0)


def _nanmedian(x):
    a = np.asarray(x, dtype=float)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else None


def _variant_report(log: _VariantLog, spec: RunSpec) -> dict:
    """One variant's figures: per push event and pooled over every scored sample."""
    scorer = log.scorer
    events = []
    matches = []  # every scored sample's match, every event
    # silent failures: isolated, but on a wrong body or off by more than the targets
    pos_t, force_t = SILENT_TARGETS.get(spec.robot, SILENT_TARGETS["talos"])

    def silent(ms, wrong_only=False):
        far = [
            not wrong_only and (m.position_error_m > pos_t or m.force_error_rel > force_t)
            for m in ms
        ]
        bad = [m.isolated and (not m.same_body or f) for m, f in zip(ms, far, strict=True)]
        return sum(bad) / len(bad) if bad else None

    for i, p in enumerate(spec.pushes):
        ev = scorer.events[_push_name(i)]
        sm = scorer.summary(ev.name)
        events.append(
            {
                "link": p.link,
                "pull": p.pull,
                "moment": list(p.moment),
                "magnitude_n": p.magnitude,
                "onset_s": sm.onset_s,
                "end_s": sm.end_s,
                "detect_delay_ms": sm.detect_delay_ms,
                "isolation_delay_ms": sm.isolation_delay_ms,
                "seen_after_ms": sm.release_delay_ms,
                "position_error_median_m": sm.position_error_median_m,
                "force_error_median": sm.force_error_median,
                "wrong_link_rate": sm.wrong_link_rate,
                "miss_rate": sm.miss_rate,
                "unisolated_rate": sm.unisolated_rate,
                "peak_force_true_n": sm.peak_force_true_n,
                "peak_force_est_n": sm.peak_force_est_n,
                "peak_lag_ms": sm.peak_lag_ms,
                "position_error_smoothed_m": sm.position_error_smoothed_m,
                "force_error_smoothed": sm.force_error_smoothed,
                "scored_ticks": sm.scored_ticks,
                "silent_failure_rate": silent(scorer.scored_matches(ev.name)),
            }
        )
        matches += scorer.scored_matches(ev.name)
    n = len(matches)
    smoothed = [scorer.smoothed_errors(name) for name in scorer.events]
    pos_sm = [x for pos, _ in smoothed for x in pos]
    force_sm = [x for _, force in smoothed for x in force]
    delays = [e["detect_delay_ms"] for e in events if e["detect_delay_ms"] is not None]
    idle_min = scorer.idle_ticks * spec.dt / 60.0
    out = {
        "events": events,
        "position_error_median_m": _nanmedian([m.position_error_m for m in matches]),
        "position_error_event_median_m": _nanmedian(
            [
                e["position_error_median_m"]
                for e in events
                if e["position_error_median_m"] is not None
            ]
        ),
        "force_error_median": _nanmedian([m.force_error_rel for m in matches]),
        "position_error_smoothed_m": _nanmedian(pos_sm),
        "force_error_smoothed": _nanmedian(force_sm),
        "wrong_link_rate": sum(m.contact is not None and not m.same_body for m in matches) / n
        if n
        else None,
        "miss_rate": sum(m.contact is None for m in matches) / n if n else None,
        "unisolated_rate": sum(m.contact is not None and not m.isolated for m in matches) / n
        if n
        else None,
        "silent_failure_rate": silent(matches),
        "silent_wrong_link_rate": silent(matches, wrong_only=True),
        "detected_events": sum(e["detect_delay_ms"] is not None for e in events),
        "n_events": len(events),
        "detect_delay_median_ms": float(np.median(delays)) if delays else None,
        "false_alarms": scorer.false_alarms,
        "false_alarm_tick_fraction": scorer.false_alarm_ticks / scorer.idle_ticks
        if scorer.idle_ticks
        else None,
        "idle_s": scorer.idle_ticks * spec.dt,
        "false_alarms_per_min": scorer.false_alarms / idle_min if idle_min > 0 else None,
        "estimator_ms_per_step": 1e3 * log.wall / max(1, int(round(spec.duration / spec.dt))),
    }
    if spec.record:
        out["series"] = {
            "t": [round(x, 6) for x in log.series["t"]],
            "f_true": [round(x, 6) for x in log.series["f_true"]],
            "f_est": [round(x, 6) for x in log.series["f_est"]],
            "alarm": [bool(x) for x in log.series["alarm"]],
            "isolated": [bool(x) for x in log.series["isolated"]],
        }
    return out


def _spec_json(spec: RunSpec) -> dict:
    return {
        "robot": spec.robot,
        "mode": spec.mode,
        "layout": spec.layout,
        "seed": spec.seed,
        "duration_s": spec.duration,
        "noise": dataclasses.asdict(spec.noise),
        "mass_error": spec.mass_error,
        "com_error_m": spec.com_error,
        "friction_nm": spec.friction,
        "warmup_s": spec.warmup,
        "settle_s": spec.settle,
        "variants": {
            name: {k: v for k, v in over.items() if k != "calibration"}
            | ({"calibrated": True} if "calibration" in over else {})
            for name, over in spec.variants
        },
        "pushes": [
            {
                "link": p.link,
                "direction": list(p.direction),
                "magnitude_n": p.magnitude,
                "start_s": p.start,
                "duration_s": p.duration,
                "profile": p.profile,
                "pull": p.pull,
                "moment_nm": list(p.moment),
            }
            for p in spec.pushes
        ],
    }
