import json

from estimator.bench import FIGURES, main, run_bench


def test_bench_measures_every_figure_on_the_situations_it_names(tmp_path):
    res = run_bench("talos", samples=30)
    for key in FIGURES:
        assert res[key]["median_us"] > 0.0 and res[key]["p99_us"] >= res[key]["median_us"]
    # each tick situation is what it says: feet only, one push on the arm, hands as well
    assert res["tick_no_contact"]["contacts"] == ["end_effector", "end_effector"]
    one = res["tick_one_contact"]["contacts"]
    assert len(one) == 3 and one[2].startswith("arm_left")
    assert len(res["tick_manip"]["contacts"]) == 5
    out = tmp_path / "bench.json"
    assert main(["--robot", "talos", "--samples", "20", "--json", str(out)]) == 0
    assert set(FIGURES) <= set(json.loads(out.read_text()))
