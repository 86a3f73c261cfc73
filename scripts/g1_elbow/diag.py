# (diagnostic of docs/evaluation/sensors/README.md, "G1 elbow"; caches calibrations in /tmp/g1e)
"""Diagnose G1 elbow push: per-tick winner link and force error."""

import collections
import os
import pickle
import sys

import numpy as np

from scenes.evaluation import dynamic
from scenes.evaluation import sensors as S
from scenes.evaluation.dynamic import PushSpec, RunSpec

os.makedirs("/tmp/g1e", exist_ok=True)
CAL = "/tmp/g1e/cal.pkl"
if os.path.exists(CAL):
    g1_cal, g1_jt_cal = pickle.load(open(CAL, "rb"))
else:
    g1_cal, g1_jt_cal, _ = S.calibrate("g1", "none", False)
    pickle.dump((g1_cal, g1_jt_cal), open(CAL, "wb"))

LOGS = []
orig = dynamic._variant_report


def patched(log, spec):
    LOGS.append(log)
    return orig(log, spec)


dynamic._variant_report = patched


def spec_for(push_i, seed, variants, robot="g1"):
    link, direction, magnitude = S.G1_PUSHES[push_i]
    warm, on, tail = 1.0, 0.4, 0.2
    push = PushSpec(link=link, direction=direction, magnitude=magnitude, start=warm, duration=on)
    return RunSpec(
        robot="g1",
        layout="none",
        seed=seed,
        duration=warm + on + tail,
        pushes=(push,),
        variants=variants,
        warmup=warm,
        sim_noise=S.sim_noise("g1", seed=seed),
        sim_friction=S.sim_friction(),
    )


def base_after(**extra):
    feet = S.G1_FEET
    common = {**S.NOISY_SENSORS, "known_contacts": feet}
    return {"method": "jt", **common, "calibration": g1_jt_cal, **S.AFTER_ISOLATION, **extra}


def summarize(name, log):
    ms = log.scorer.scored_matches("eval_push0")
    links = collections.Counter(m.contact.link if m.contact is not None else None for m in ms)
    right = [m.force_error_rel for m in ms if m.contact is not None and m.same_body]
    wrong = [m.force_error_rel for m in ms if m.contact is not None and not m.same_body]
    allf = [m.force_error_rel for m in ms]
    iso = sum(m.isolated for m in ms)
    guess = sum(m.contact is not None and m.contact.guess for m in ms)

    def med(x):
        return np.nanmedian(x) if len(x) else float("nan")

    pos = [m.position_error_m for m in ms]
    print(
        f"{name:28s} n={len(ms)} force {100 * med(allf):5.1f}% pos {100 * med(pos):5.2f}cm  "
        f"right {len(right)} ({100 * med(right):.1f}%)  "
        f"wrong {len(wrong)} ({100 * med(wrong):.1f}%) "
        f"iso {iso} guess {guess}  links {dict(links.most_common(5))}"
    )
    per = collections.defaultdict(lambda: [0, 0, []])
    for m in ms:
        if m.contact is None:
            continue
        p = per[m.contact.link]
        p[0 if m.isolated else 1] += 1
        p[2].append(m.force_error_rel)
    for k, (i, g, f) in per.items():
        if i + g >= 5:
            print(f"      {k:28s} isolated {i:4d} guess {g:4d} force med {100 * np.median(f):.1f}%")
    return ms


if __name__ == "__main__":
    variants = eval(sys.argv[1])  # list of (name, extra dict)
    seeds = [int(s) for s in sys.argv[2].split(",")]
    push_i = int(sys.argv[3]) if len(sys.argv) > 3 else 1
    for seed in seeds:
        LOGS.clear()
        vs = tuple((n, base_after(**ex)) for n, ex in variants)
        out = dynamic.run(spec_for(push_i, seed, vs))
        print("seed", seed, "wall", round(out["wall_time_s"], 1))
        for log in LOGS:
            summarize(log.name, log)
