"""The benchmark command: every part of a tick gets a figure (no timing is asserted)."""

from __future__ import annotations

import json

from scenes.__main__ import main
from scenes.bench import PARTS


def test_bench_prints_and_writes_every_part(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "push_torso", "--duration", "0.05", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    for part in PARTS:
        assert part in text
    (row,) = json.loads(out.read_text())["rows"]
    assert row["scenario"] == "push_torso" and row["ticks"] == 50
    assert set(row["us_per_tick"]) == set(PARTS)
    assert all(v >= 0.0 for v in row["us_per_tick"].values())
    assert row["us_per_tick"]["estimator"] > 0.0 and row["us_per_tick"]["mj_step"] > 0.0
