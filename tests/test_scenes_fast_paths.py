"""The controller's clamp gives the values of ``min(max())``, which it replaces, bit for bit
(the scorer's contact rows are checked against the truth in test_scenes_truth.py)."""

from __future__ import annotations

import math

import numpy as np

from scenes.controller import _clamp


def test_clamp_is_min_of_max_in_every_case():
    rng = np.random.default_rng(5)
    special = [0.0, -0.0, 1.0, -1.0, math.inf, -math.inf, math.nan]
    values = special + rng.normal(size=40).tolist()
    for x in values:
        for lo in values[:12]:
            for hi in values[:12]:
                want, got = min(max(x, lo), hi), _clamp(x, lo, hi)
                assert (math.isnan(want) and math.isnan(got)) or (
                    want == got and math.copysign(1.0, want) == math.copysign(1.0, got)
                )
