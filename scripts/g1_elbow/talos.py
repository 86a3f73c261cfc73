# (diagnostic of docs/evaluation/sensors/README.md, "G1 elbow"; caches calibrations in /tmp/g1e)
import os
import pickle
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import diag

from scenes.evaluation import dynamic
from scenes.evaluation import sensors as S
from scenes.evaluation.dynamic import RunSpec
from scenes.evaluation.experiments import PUSHES_8, push_schedule

os.makedirs("/tmp/g1e", exist_ok=True)
CAL = "/tmp/g1e/cal_talos.pkl"
if os.path.exists(CAL):
    cal = pickle.load(open(CAL, "rb"))
else:
    _, cal, _ = S.calibrate("talos", "paper", False)
    pickle.dump(cal, open(CAL, "wb"))
common = {
    **S.NOISY_SENSORS,
    "known_contacts": S.TALOS_FEET,
    "method": "jt",
    "calibration": cal,
    **S.AFTER_ISOLATION,
}
vs = (("after", {**common, "deepen_chi2": False}), ("after_deep", {**common, "deepen_chi2": True}))
for i in [int(x) for x in sys.argv[1].split(",")]:
    warm, on, tail = 1.0, 0.4, 0.2
    seed = 160 + i
    spec = RunSpec(
        layout="paper",
        seed=seed,
        duration=warm + on + tail,
        pushes=push_schedule((PUSHES_8[i],), warm, on, 0.0),
        variants=vs,
        warmup=warm,
        sim_noise=S.sim_noise("talos", seed=seed),
        sim_friction=S.sim_friction(),
    )
    diag.LOGS.clear()
    out = dynamic.run(spec)
    print("push", i, PUSHES_8[i][0], "seed", seed, "wall", round(out["wall_time_s"], 1))
    for log in diag.LOGS:
        diag.summarize(log.name, log)
