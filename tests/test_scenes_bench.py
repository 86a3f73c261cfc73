"""The benchmark command: every part of a tick gets a figure (no timing is asserted)."""

from __future__ import annotations

import json

import pytest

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


def test_bench_rounds_report_the_best_and_the_median_plain_run(tmp_path, capsys):
    out = tmp_path / "bench.json"
    args = ["bench", "push_torso", "--duration", "0.03", "--rounds", "3", "--json", str(out)]
    assert main(args) == 0
    assert "rtf med" in capsys.readouterr().out
    data = json.loads(out.read_text())
    (row,) = data["rows"]
    assert data["rounds"] == 3 and len(row["plain_runs"]) == 3
    costs = sorted(r["us_per_tick"] for r in row["plain_runs"])
    assert row["plain_us_per_tick"] == costs[0]
    assert row["plain_us_per_tick_median"] == costs[1]
    best = min(row["plain_runs"], key=lambda r: r["us_per_tick"])
    assert row["rtf_cpu"] == best["rtf_cpu"] and row["rtf_wall"] == best["rtf_wall"]
    # the runs without truth and scoring: their own best and median, one per round
    sim_est = sorted(r["sim_estimator_us_per_tick"] for r in row["plain_runs"])
    assert row["sim_estimator_us_per_tick"] == sim_est[0] > 0.0
    assert row["sim_estimator_us_per_tick_median"] == sim_est[1]
    assert row["rtf_sim_estimator"] == pytest.approx(1e3 / sim_est[0])  # 1 ms ticks


def test_unscored_run_skips_truth_and_scoring_and_restores_them(monkeypatch):
    from scenes import bench, runner, simulation
    from scenes.scenario import load_scenario

    calls = {"truth": 0, "score": 0}
    truth, tick = simulation.Simulation.true_tau_ext, runner._Scorer.tick

    def counted_truth(self):
        calls["truth"] += 1
        return truth(self)

    def counted_tick(self, *args):
        calls["score"] += 1
        return tick(self, *args)

    monkeypatch.setattr(simulation.Simulation, "true_tau_ext", counted_truth)
    monkeypatch.setattr(runner._Scorer, "tick", counted_tick)
    sc = load_scenario("push_torso", duration=0.02)
    assert bench._sim_estimator_run(sc) > 0.0
    assert calls == {"truth": 0, "score": 0}
    # the patched methods are back: a plain run scores every tick again
    runner.run_scenario(sc)
    assert calls == {"truth": 20, "score": 20}


def test_bench_rejects_fewer_than_one_round(capsys):
    with pytest.raises(SystemExit):
        main(["bench", "push_torso", "--rounds", "0"])
    assert "--rounds must be at least 1, got 0" in capsys.readouterr().err
