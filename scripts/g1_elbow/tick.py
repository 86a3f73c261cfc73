# (diagnostic of docs/evaluation/sensors/README.md, "G1 elbow"; caches calibrations in /tmp/g1e)
"""Record per-tick isolator inputs/outputs on the G1 elbow push (one variant)."""

import collections
import os
import pickle
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import diag

from estimator.isolation.isolator import Isolator
from scenes.evaluation import dynamic

REC = []
orig = Isolator.joint_torque_path


def rec(self, tau, rows, joints, *a, **kw):
    res = orig(self, tau, rows, joints, *a, **kw)
    active = self.active_joints(tau, frozenset(joints))
    REC.append(
        dict(
            tau=tau.copy(),
            active=sorted(active),
            base=self.base_active(tau),
            thr=self.row_threshold.copy(),
            msg=res.message,
            contacts=[
                (
                    c.link,
                    c.isolated,
                    c.guess,
                    tuple(c.alternatives or ()),
                    np.linalg.norm(c.wrench_world[:3]),
                )
                for c in res.contacts
            ],
        )
    )
    return res


Isolator.joint_torque_path = rec
extra = eval(sys.argv[1]) if len(sys.argv) > 1 else {}
seed = int(sys.argv[2]) if len(sys.argv) > 2 else 161
vs = (("v", diag.base_after(**extra)),)
out = dynamic.run(diag.spec_for(1, seed, vs))
robot = dynamic.cached_robot("g1", "none")
names = list(robot.model.names)
pickle.dump((REC, names), open(f"/tmp/g1e/rec_{seed}.pkl", "wb"))
# summarize push ticks (REC entries during push: those with non-foot contacts)
cnt = collections.Counter()
for r in REC[-500:]:
    arm = [c for c in r["contacts"] if "ankle" not in c[0]]
    key = (
        tuple(
            names[j]
            for j in r["active"]
            if "left_sh" in names[j] or "elbow" in names[j] or "wrist" in names[j]
        ),
        tuple((c[0], c[1]) for c in arm),
    )
    cnt[key] += 1
for k, n in cnt.most_common(15):
    print(n, k)
