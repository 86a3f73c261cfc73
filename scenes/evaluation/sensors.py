"""Section "real sensors": friction, offsets and base-twist noise, before and after.

The simulated robot has joint friction (Coulomb 0.5 N m and viscous 0.1 N m s/rad on every
joint, MuJoCo ``frictionloss`` / ``damping``), constant offsets on joint torques (std 0.3 N m)
and F/T channels (1 N / 0.1 N m), seeded per robot (``OFFSET_SEED``: the same offsets in every
recording, as on one real robot), on top of the realistic noise (``NoiseConfig.realistic``:
tau 0.5 N m, F/T 1 N / 0.05 N m, joint velocity 1e-3 rad/s, accelerometer 0.02 m/s^2).

"before": the estimator as shipped for noisy sensors (``EstimatorConfig.noisy_sensors``:
adaptive thresholds, 5 ms F/T wrench filter), feet as known contacts, knowing nothing of
friction or offsets. "after": the same with the ``Calibration`` identified by
``estimator.calibrate`` from a separate, contact-free recording (the robot standing and waving
its arms, another noise seed; the friction of the joints it does not identify, the legs among
them, set to the identified joints' median), plus the base-twist filter
(``base_twist_filter_time`` with the accelerometer) where the base twist is noisy: the
base-twist rows add white noise 1e-3 (m/s, rad/s) on the base twist. Since session 9 'after'
also isolates from the residual averaged over the push (``EstimatorConfig.isolation_window``) and
re-chooses best guesses by chi-square (``best_guess_chi2``): ``AFTER_ISOLATION`` (since
session 10 with a 10 ms window instead of 50 ms; since session 11 moving a contact into a quiet
child body by chi-square, ``deepen_chi2``). 'jt_band' is 'after' with static friction as a
bounded unknown (``EstimatorConfig.stiction_band``, ``estimator.stiction``).

Layout "distal" (TALOS's real sensors: F/T at ankles and wrists, joint torques elsewhere,
method "auto") gets its own rows: there thigh and shin pushes are identifiable (the ankle
sensors measure the feet), which on the jt path with the feet as known contacts they are not
(on a planted leg the hip rows repeat the base rows: as many equations as unknowns for a
contact anywhere on the thigh). The jt rows are also summarised without those two pushes.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from .dynamic import PushSpec, RunSpec

OFFSET_SEED = 4242
FRICTION = {"coulomb": 0.5, "viscous": 0.1}
VARIED_FRICTION = (0.5, 1.5)  # per-joint factors on FRICTION in the robustness rows
VARIED_FRICTION_SEED = 2027
OFFSETS = {"tau": 0.3, "ft_force": 1.0, "ft_torque": 0.1}
BASE_TWIST_NOISE = 1e-3
BASE_FILTER_TIME = 0.01  # [s] base-twist filter of the "after" variants under base-twist noise
CALIBRATION_SECONDS = {"full": 8.0, "quick": 3.0}
CALIBRATION_SEED = 901
CALIBRATION_MOTION = "wave"  # scenes.controller.MotionConfig.kind of the calibration recording
# EstimatorConfig.noisy_sensors(): adaptive thresholds and the 5 ms F/T wrench filter
NOISY_SENSORS = {"adaptive_thresholds": True, "threshold_sigma": 8.0, "wrench_filter_time": 0.005}
# what 'after' adds to the calibration on the joint-torque path (estimator.weighting); the
# window was 0.05 s in session 9: 0.01 s is better on every torso and pelvis push (session 10,
# docs/evaluation/sensors/README.md: a long mean mixes residuals of a swaying robot)
# since session 11 also the search's quiet-child rule in units of noise (deepen_chi2: G1's elbow
# push, whose shoulder-yaw torque is ~3 sigma and under threshold; the same README)
AFTER_ISOLATION = {"isolation_window": 0.01, "best_guess_chi2": True, "deepen_chi2": True}
# the friction band (estimator.stiction), measured on the jt path as its own variant 'jt_band'
# ('after' plus the band); not in 'after': it did not help
BAND = {"stiction_band": True}
LEG_PUSH_LINKS = ("leg_left_3_link", "leg_right_4_link")  # thigh, shin: jt-unidentifiable
# report.py's conditions of the section, beyond its own: (key prefix, label, targets, [skip])
EXTRA_CONDITIONS = (
    (
        "talos/push",
        "TALOS, noise + friction + offsets, without the thigh and shin pushes",
        {"jt": (0.02, 0.05, 0.05)},
        LEG_PUSH_LINKS,
    ),
    (
        "talos_varied/push",
        "TALOS, noise + offsets + per-joint friction (each joint 0.5x to 1.5x of 0.5 N m and "
        "0.1 N m s/rad)",
        {"jt": (0.02, 0.05, 0.05), "ft": (0.01, 0.03, None)},
    ),
    (
        "talos_distal/push",
        "TALOS distal (F/T at ankles and wrists, method auto), noise + friction + offsets",
        {"ft": (0.02, 0.05, 0.05)},
    ),
)
NOTE = (
    "Since session 9, 'after' on the joint-torque path also isolates from the residual "
    "averaged over the push (`EstimatorConfig.isolation_window = "
    f"{AFTER_ISOLATION['isolation_window']:g}` s since session 10, 0.05 s before; restarted "
    "when a row leaves the mean by more "
    "than 8 sigma of its noise) and gives a best guess to the rival body with the smallest "
    "residual in units of noise (`best_guess_chi2`; a guess stays a guess) and, since session "
    "11, moves a contact into a quiet child body when that lowers the chi-square by 9 "
    "(`deepen_chi2`); 'calibrated' is the "
    "calibration alone (session 8's 'after'); 'band' is 'after' with the friction band "
    "(`stiction_band`: the friction of each joint at rest an unknown in [-c, c]). 'silent "
    "failures' are the scored ticks reported isolated but on a wrong body or off by more than "
    "the targets (2 cm / 5 % TALOS, 3 cm / 8 % G1), the mean over the pushes. "
    "Thigh and shin pushes are not identifiable on "
    "the jt path with "
    "the feet as known contacts (on a planted leg the hip rows repeat the base rows); the jt "
    "rows are also given without them, and layout `distal` (TALOS's real sensors: F/T at "
    "ankles and wrists, method auto, joint torques elsewhere) has its own rows (`ft` = method "
    "auto there), calibrated on a recording with that layout.\n"
)
BASE_TWIST_PUSHES = (0, 2, 5, 7)  # of the 8 pushes: torso, upper arm, thigh, pelvis

# G1 pushes (chest, arm, pelvis): (link, approach direction, magnitude [N])
G1_PUSHES = (
    ("torso_link", (-1.0, 0.0, 0.0), 40.0),
    ("left_elbow_link", (0.0, -1.0, 0.0), 30.0),
    ("pelvis_contour_link", (-1.0, 0.0, 0.0), 40.0),  # the pelvis body's collision link
)
G1_FEET = ("left_ankle_roll_link", "right_ankle_roll_link")
TALOS_FEET = ("left_sole_link", "right_sole_link")


def sim_noise(robot: str, base_twist: float = 0.0, seed: int = 0):
    """The simulated sensors of this section (``scenes.NoiseConfig``)."""
    from scenes.bridge import ChannelNoise, NoiseConfig
    from scenes.friction import with_offsets

    noise = with_offsets(NoiseConfig.realistic(seed=seed), **OFFSETS)
    if base_twist:
        noise = replace(noise, base_twist=ChannelNoise(std=base_twist))
    return replace(noise, offset_seed=OFFSET_SEED + (0 if robot == "talos" else 1))


def sim_friction(robot: str | None = None):
    """This section's joint friction: every joint the same (``FRICTION``), or with ``robot``,
    each joint's Coulomb and viscous terms scaled by its own factor drawn uniformly in
    ``VARIED_FRICTION`` (seeded, the same in every run of a robot): the robustness rows, where a
    calibration that pools unidentified joints is biased."""
    from scenes.friction import JointFriction

    if robot is None:
        return JointFriction(**FRICTION)
    from estimator import load_robot

    names = load_robot(robot, sensors="none").joint_names
    rng = np.random.default_rng([VARIED_FRICTION_SEED, len(names)])
    lo, hi = VARIED_FRICTION
    scale = rng.uniform(lo, hi, size=(len(names), 2))
    joints = {
        n: (FRICTION["coulomb"] * a, FRICTION["viscous"] * b)
        for n, (a, b) in zip(names, scale.tolist(), strict=True)
    }
    return JointFriction(**FRICTION, joints=joints)


def record_calibration_log(
    robot: str,
    layout: str,
    seconds: float,
    seed: int = CALIBRATION_SEED,
    motion: str | None = None,
    friction=None,
):
    """(robot model, truth, log): a contact-free recording (standing, arms waving; ``motion``
    default ``CALIBRATION_MOTION``) as an ``estimator.replay`` ``MeasurementLog``, with this
    section's friction, offsets and noise; truth: the simulation's Coulomb and viscous friction
    (every joint) and each joint torque's offset (the recording's mean of measured minus clean
    torque, within about 0.5 N m / sqrt(samples) of it)."""
    from estimator.replay import MeasurementLog
    from scenes.controller import MotionConfig
    from scenes.simulation import SimConfig, Simulation

    sim = Simulation(
        SimConfig(
            robot=robot,
            sensors=layout,
            seed=seed,
            friction=friction or sim_friction(),
            noise=sim_noise(robot),
            motion=MotionConfig(kind=motion or CALIBRATION_MOTION),
        )
    )
    rows = {"t": [], "q": [], "v": [], "tau": [], "ft": []}
    tau_offset = []  # measured minus clean joint torques: offset plus zero-mean noise
    for _ in range(int(round(seconds / sim.dt))):
        sim.step()
        m = sim.measurement()
        tau_offset.append(m.tau - sim.measurement(noise=False).tau)
        rows["t"].append(m.t)
        rows["q"].append(m.q)
        rows["v"].append(m.v)
        rows["tau"].append(m.tau)
        rows["ft"].append(m.ft)
    has_ft = bool(sim.robot.sensors)
    per_joint = (friction or sim_friction()).per_joint(sim.robot.joint_names)
    truth = {
        "coulomb": [per_joint[n][0] for n in sim.robot.joint_names],
        "viscous": [per_joint[n][1] for n in sim.robot.joint_names],
        "joint_offset": np.mean(tau_offset, axis=0).tolist(),
    }
    return (
        sim.robot,
        truth,
        MeasurementLog(
            t=np.array(rows["t"]),
            q=np.array(rows["q"]),
            v=np.array(rows["v"]),
            tau=np.array(rows["tau"]),
            robot=robot,
            layout=layout,
            dt=sim.dt,
            ft=np.array(rows["ft"]) if has_ft else None,
            ft_names=[s.name for s in sim.robot.sensors] if has_ft else None,
        ),
    )


def calibrate(robot: str, layout: str, quick: bool, friction=None):
    """(calibration for ``layout``, the same without F/T sensors, fit report); ``friction``:
    the simulated joint friction (default ``sim_friction()``)."""
    from estimator.calibrate import identify

    t0 = time.perf_counter()
    model, truth, log = record_calibration_log(
        robot, layout, CALIBRATION_SECONDS[_size(quick)], friction=friction
    )
    feet = TALOS_FEET if robot == "talos" else G1_FEET
    cal, fit = identify(model, log, feet)
    fit = dict(
        fit,
        truth=truth,
        joint_names=list(model.joint_names),
        coulomb=cal.coulomb.tolist(),
        viscous=cal.viscous.tolist(),
        joint_offset=cal.joint_offset.tolist(),
    )
    jt_cal = replace(cal, sensor_names=(), ft_offset=np.zeros((0, 6)))
    fit = dict(fit, wall_s=time.perf_counter() - t0, seconds=len(log.t) * log.dt)
    return cal, jt_cal, fit


def _size(quick: bool) -> str:
    return "quick" if quick else "full"


def variants(
    robot: str, cal, jt_cal, with_ft: bool, base_filter: bool = False, layout_distal: bool = False
) -> tuple:
    """(name, EstimatorConfig overrides) of the before / after estimators; on the jt path also
    "jt_calibrated", the calibration alone (the 'after' of session 8), so the effect of
    ``AFTER_ISOLATION`` shows on its own, and "jt_band", 'after' with the friction band
    (``BAND``). ``layout_distal``: the F/T (auto) variants only."""
    feet = TALOS_FEET if robot == "talos" else G1_FEET
    common = {**NOISY_SENSORS, "known_contacts": feet}
    after = {"base_twist_filter_time": BASE_FILTER_TIME} if base_filter else {}
    jt_cal_only = {"method": "jt", **common, **after, "calibration": jt_cal}
    out = [
        ("jt_before", {"method": "jt", **common}),
        ("jt_calibrated", jt_cal_only),
        ("jt_after", {**jt_cal_only, **AFTER_ISOLATION}),
        ("jt_band", {**jt_cal_only, **AFTER_ISOLATION, **BAND}),
    ]
    if with_ft:
        ft_after = {**common, **after, "calibration": cal}
        if layout_distal:
            ft_after.update(AFTER_ISOLATION)  # (auto: its joint-torque part isolates the legs)
            out = []
        out += [
            ("ft_before", {"method": "auto", **common}),
            ("ft_after", {"method": "auto", **ft_after}),
        ]
    return tuple(out)


def build_tasks(quick: bool, pushes_talos, schedule) -> list:
    """The section's tasks: ("sensors", key, "run", {"spec": RunSpec}) plus the calibration
    reports ("sensors", "calibration_<robot>", "report", {...})."""
    tasks = []
    warm, on, tail = (0.5, 0.25, 0.1) if quick else (1.0, 0.4, 0.2)
    talos_cal, talos_jt_cal, talos_fit = calibrate("talos", "paper", quick)
    tasks.append(("sensors", "calibration_talos", "report", {"report": talos_fit}))
    talos_variants = variants("talos", talos_cal, talos_jt_cal, with_ft=True)
    pushes = pushes_talos[2:4] if quick else pushes_talos

    def talos_push(i, push, variants_, friction=None, layout="paper"):
        """The run of TALOS push i (seed 60 + i) for the estimators ``variants_``."""
        return RunSpec(
            layout=layout,
            seed=60 + i,
            duration=warm + on + tail,
            pushes=schedule((push,), warm, on, 0.0),
            variants=variants_,
            warmup=warm,
            sim_noise=sim_noise("talos", seed=60 + i),
            sim_friction=friction or sim_friction(),
        )

    for i, push in enumerate(pushes):
        spec = talos_push(i, push, talos_variants)
        tasks.append(("sensors", f"talos/push{i}", "run", {"spec": spec}))
        if not quick and i not in BASE_TWIST_PUSHES:
            continue
        noisy_base = replace(
            spec,
            sim_noise=sim_noise("talos", BASE_TWIST_NOISE, seed=60 + i),
            variants=variants("talos", talos_cal, talos_jt_cal, with_ft=True, base_filter=True),
        )
        tasks.append(("sensors", f"talos_base_twist/push{i}", "run", {"spec": noisy_base}))
    varied = sim_friction("talos")
    varied_cal, varied_jt_cal, varied_fit = calibrate("talos", "paper", quick, friction=varied)
    tasks.append(("sensors", "calibration_talos_varied", "report", {"report": varied_fit}))
    varied_variants = variants("talos", varied_cal, varied_jt_cal, with_ft=True)
    for i, push in enumerate(pushes):
        spec = talos_push(i, push, varied_variants, friction=varied)
        tasks.append(("sensors", f"talos_varied/push{i}", "run", {"spec": spec}))
    distal_cal, distal_jt_cal, distal_fit = calibrate("talos", "distal", quick)
    tasks.append(("sensors", "calibration_talos_distal", "report", {"report": distal_fit}))
    distal_variants = variants("talos", distal_cal, distal_jt_cal, True, layout_distal=True)
    for i, push in enumerate(pushes):
        spec = talos_push(i, push, distal_variants, layout="distal")
        tasks.append(("sensors", f"talos_distal/push{i}", "run", {"spec": spec}))
    idle = 3.0 if quick else 60.0
    tasks.append(
        (
            "sensors",
            "talos/idle",
            "run",
            {
                "spec": RunSpec(
                    seed=77,
                    duration=warm + idle,
                    variants=talos_variants
                    if quick
                    else tuple(v for v in talos_variants if v[0].endswith("_after")),
                    warmup=warm,
                    sim_noise=sim_noise("talos", seed=77),
                    sim_friction=sim_friction(),
                )
            },
        )
    )
    g1_cal, g1_jt_cal, g1_fit = calibrate("g1", "none", quick)
    tasks.append(("sensors", "calibration_g1", "report", {"report": g1_fit}))
    g1_variants = variants("g1", g1_cal, g1_jt_cal, with_ft=False)
    for i, (link, direction, magnitude) in enumerate(G1_PUSHES[:2] if quick else G1_PUSHES):
        push = PushSpec(link=link, direction=direction, magnitude=magnitude, start=warm)
        spec = RunSpec(
            robot="g1",
            layout="none",
            seed=80 + i,
            duration=warm + on + tail,
            pushes=(replace(push, duration=on),),
            variants=g1_variants,
            warmup=warm,
            sim_noise=sim_noise("g1", seed=80 + i),
            sim_friction=sim_friction(),
        )
        tasks.append(("sensors", f"g1/push{i}", "run", {"spec": spec}))
    return tasks


def report(report: dict) -> dict:
    """A calibration's fit report, as a task result."""
    return dict(report)
