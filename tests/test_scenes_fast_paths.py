"""The scenes' fast paths give the values of the plain forms they replace, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from scenes import Impact, Push, SimConfig, Simulation, Table
from scenes.controller import _clamp


@pytest.mark.parametrize("mode", ["standing", "fixed"])
def test_event_contact_rows_are_the_contacts_of_the_truth_without_floor(mode):
    sim = Simulation(
        SimConfig(
            robot="talos",
            mode=mode,
            sensors="distal",
            settle=0.1,
            tables=(Table(center_xy=(0.15, 0.46), size=(0.3, 0.16, 0.05), press=0.004),),
            impacts=(Impact(link="leg_right_4_link", speed=1.5, start=0.0, distance=0.05),),
        )
    )
    sim.add_push(Push(link="torso_2_link", point_link=(0.1, 0.0, 0.1), force_world=(0, 40, 10)))
    kinds = set()
    for _ in range(60):
        sim.step()
        rows = sim.event_contact_rows()
        contacts = sim.truth(floor=False).contacts
        kinds |= {c.kind for c in contacts}
        assert rows == [
            (c.source, c.link, c.point_world.tolist(), c.wrench_world[:3].tolist())
            for c in contacts
        ]
    assert {"push", "table", "impactor"} <= kinds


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
