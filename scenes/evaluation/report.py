"""Tables, plots and the markdown report, all generated from the evaluation's JSON.

``build_tables(experiments)`` derives every table from the raw results (numbers rounded to four
significant digits, in the units of the column headers); ``render_markdown(doc)`` prints those
tables verbatim, so the report's numbers equal the JSON's by construction;
``parse_markdown_tables`` reads them back for the test.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from estimator.files import save_figure

from .experiments import SWEEP_UNITS
from .static import SITUATION_LABELS, SITUATIONS, TABLE_ROWS

SWEEP_GROUPS = (
    ("noise", ("tau", "ft", "v_joint", "base_twist")),
    ("model", ("mass", "com", "friction")),
    ("assumptions", ("pull", "moment")),
)
METHOD_LABEL = {
    "jt": "jt (joint torques)",
    "ft": "F/T (auto)",
    "ft_filter5ms": "F/T (auto), wrench filter 5 ms",
    "ft_filter10ms": "F/T (auto), wrench filter 10 ms",
}


def sig(x, digits: int = 4):
    """``x`` rounded to ``digits`` significant digits (None / ints / strings unchanged)."""
    if x is None or isinstance(x, bool | str | int):
        return x
    x = float(x)
    if not math.isfinite(x):
        return None
    return float(f"{x:.{digits}g}")


def _scaled(x, k):
    return None if x is None else x * k


def _pct(x):
    return sig(_scaled(x, 100.0))


def _cm(x):
    return sig(_scaled(x, 100.0))


def _table(tid, title, columns, rows, note=""):
    return {
        "id": tid,
        "title": title,
        "columns": list(columns),
        "rows": [[sig(c) for c in r] for r in rows],
        "note": note,
    }


# ------------------------------------------------------------------------------------ tables
def build_tables(ex: dict) -> list[dict]:
    """Every table of the report from the raw experiment results."""
    tables = []
    if "ideal" in ex:
        rows = []
        for key in sorted(ex["ideal"]):
            r = ex["ideal"][key]
            for m in ("jt", "ft"):
                b = r[m]
                rows.append(
                    [
                        r["meta"]["robot"],
                        r["meta"]["mode"],
                        METHOD_LABEL[m],
                        b["cases"],
                        _pct(b["success_rate"]),
                        _pct(b["rd0_success_rate"]),
                        b["by_rank_deficit"].get("0", {}).get("count", 0),
                        _pct(b.get("sensed_success_rate")) if m == "ft" else None,
                        sig(b["max_position_error_m"]),
                        sig(b["max_force_error_rel"]),
                        sig(b["mean_time_ms"]),
                    ]
                )
        tables.append(
            _table(
                "ideal",
                "Ideal analysis (exact data, thresholds 1e-3; success = every contact within "
                "1e-6 m and 1e-6 relative force)",
                [
                    "robot",
                    "mode",
                    "method",
                    "cases",
                    "success [%]",
                    "success RD=0 [%]",
                    "RD=0 cases",
                    "pure F/T success [%]",
                    "max position error [m]",
                    "max force error (rel)",
                    "mean time [ms]",
                ],
                rows,
            )
        )
    if "timeseries" in ex:
        rows = []
        for mode in ("floating", "standing"):
            r = ex["timeseries"].get(mode)
            if r is None:
                continue
            for name, v in r["variants"].items():
                e = v["events"][0]
                rows.append(
                    [
                        mode,
                        name,
                        e["detect_delay_ms"],
                        e["isolation_delay_ms"],
                        e["peak_lag_ms"],
                        sig(e["peak_force_true_n"]),
                        sig(e["peak_force_est_n"]),
                        _pct(e["force_error_median"]),
                        _cm(e["position_error_median_m"]),
                        e["seen_after_ms"],
                        v["false_alarms"],
                    ]
                )
        tables.append(
            _table(
                "timeseries",
                "Half-sine pulse (100 N peak, 20 ms contact = half of a 40 ms cycle) on "
                "arm_left_3_link, K_O = 500, 1 kHz, thresholds 1e-3, no noise",
                [
                    "mode",
                    "variant",
                    "detection delay [ms]",
                    "isolation delay (1 cm) [ms]",
                    "peak lag [ms]",
                    "true peak [N]",
                    "estimated peak [N]",
                    "median force error [%]",
                    "median position error [cm]",
                    "seen after the end [ms]",
                    "false alarms",
                ],
                rows,
            )
        )
    if "sensor_table" in ex:
        rows = []
        for layout, method in TABLE_ROWS:
            for sit in SITUATIONS:
                r = ex["sensor_table"].get(f"{sit}/{layout}/{method}")
                if r is None:
                    continue
                rows.append(
                    [
                        layout,
                        "jt"
                        if method == "jt"
                        else ("F/T (auto)" if method == "auto" else "F/T only"),
                        SITUATION_LABELS[sit],
                        r["n"],
                        _pct(r["detected"]),
                        _pct(r["isolated"]),
                        _pct(r["identified"]),
                        _cm(r["position_error_median_m"]),
                        _pct(r["force_error_median"]),
                    ]
                )
        tables.append(
            _table(
                "sensor_table",
                "Sensor table (paper Table II) measured on static ideal cases of TALOS (random "
                "configurations and contacts, exact data): detected / isolated within 1 cm / "
                "identified within 5 %",
                [
                    "layout",
                    "path",
                    "situation",
                    "cases",
                    "detected [%]",
                    "isolated [%]",
                    "identified [%]",
                    "median position error [cm]",
                    "median force error [%]",
                ],
                rows,
            )
        )
    if "sweeps" in ex:
        sw = ex["sweeps"]
        for group, kinds in SWEEP_GROUPS:
            rows = []
            for kind in kinds:
                for level, r in _levels(sw, kind):
                    for m in ("jt", "ft"):
                        v = r["variants"][m]
                        rows.append(
                            [
                                kind,
                                level,
                                METHOD_LABEL[m],
                                _cm(v["position_error_median_m"]),
                                _pct(v["force_error_median"]),
                                _pct(v["wrong_link_rate"]),
                                _pct(v["miss_rate"]),
                                f"{v['detected_events']}/{v['n_events']}",
                                sig(v["false_alarms_per_min"]),
                                _pct(v["false_alarm_tick_fraction"]),
                                sig(v["idle_s"]),
                            ]
                        )
            tables.append(
                _table(
                    f"sweep_{group}",
                    {
                        "noise": "Noise sweeps (TALOS standing, paper layout, adaptive thresholds)",
                        "model": "Model error sweeps (estimator's model perturbed; friction in "
                        "MuJoCo only)",
                        "assumptions": "Contacts that break the pushing-force / no-moment "
                        "assumption",
                    }[group],
                    [
                        "sweep",
                        "level",
                        "path",
                        "median position error [cm]",
                        "median force error [%]",
                        "wrong link [%]",
                        "missed ticks [%]",
                        "detected pushes",
                        "false alarms [1/min]",
                        "alarm time while idle [%]",
                        "idle time [s]",
                    ],
                    rows,
                    note="level 0 is the shared noise-free, exact-model baseline run; a "
                    "permanent alarm is one episode per idle stretch, so read the false-alarm "
                    "rate together with the alarm time",
                )
            )
    if "adaptive" in ex:
        r = ex["adaptive"]["realistic"]
        base = ex.get("sweeps", {}).get("baseline")
        rows = []
        for name, v in r["variants"].items():
            method = name.split("_")[0]
            d0 = None
            if base is not None:
                links = {e["link"] for e in v["events"]}
                same = [
                    e["detect_delay_ms"]
                    for e in base["variants"][method]["events"]
                    if e["link"] in links and e["detect_delay_ms"] is not None
                ]
                d0 = float(np.median(same)) if same else None
            d = v["detect_delay_median_ms"]
            rows.append(
                [
                    name,
                    v["false_alarms"],
                    sig(v["false_alarms_per_min"]),
                    _pct(v["false_alarm_tick_fraction"]),
                    sig(v["idle_s"]),
                    f"{v['detected_events']}/{v['n_events']}",
                    sig(d),
                    sig(d0),
                    sig(None if d is None or d0 is None else d - d0),
                ]
            )
        tables.append(
            _table(
                "adaptive",
                "Standing with realistic noise (tau 0.5 N m, F/T 1 N / 0.05 N m, joint velocity "
                "1e-3 rad/s): fixed default thresholds vs adaptive thresholds",
                [
                    "variant",
                    "false alarms",
                    "false alarms [1/min]",
                    "alarm ticks while idle [%]",
                    "idle time [s]",
                    "detected pushes",
                    "median detection delay [ms]",
                    "noise-free delay [ms]",
                    "delay cost [ms]",
                ],
                rows,
            )
        )
    if "target" in ex:
        runs = [ex["target"][k] for k in sorted(ex["target"], key=lambda k: int(k[4:]))]
        rows = []
        variants = list(runs[0]["variants"])
        for m in variants:
            evs = [e for r in runs for e in r["variants"][m]["events"]]
            p = _median([e["position_error_median_m"] for e in evs])
            f = _median([e["force_error_median"] for e in evs])
            ok = p is not None and f is not None and p <= 0.02 and f <= 0.05
            rows.append(
                [
                    METHOD_LABEL[m],
                    len(evs),
                    sum(e["detect_delay_ms"] is not None for e in evs),
                    _cm(p),
                    _pct(f),
                    _cm(_median([e["position_error_smoothed_m"] for e in evs])),
                    _pct(_median([e["force_error_smoothed"] for e in evs])),
                    _pct(_median([e["wrong_link_rate"] for e in evs])),
                    _pct(_median([e["miss_rate"] for e in evs])),
                    "yes" if ok else "no",
                ]
            )
        tables.append(
            _table(
                "target",
                "Numbers to beat: single pushes on TALOS standing with realistic noise "
                "(target: median position error <= 2 cm, force error <= 5 %); medians over "
                "the pushes of each push's median",
                [
                    "path",
                    "pushes",
                    "detected",
                    "median position error [cm]",
                    "median force error [%]",
                    "10 ms average: position error [cm]",
                    "10 ms average: force error [%]",
                    "wrong link [%]",
                    "missed ticks [%]",
                    "target met (per tick)",
                ],
                rows,
            )
        )
        rows = []
        for m in variants:
            for e in (e for r in runs for e in r["variants"][m]["events"]):
                rows.append(
                    [
                        METHOD_LABEL[m],
                        e["link"],
                        _cm(e["position_error_median_m"]),
                        _pct(e["force_error_median"]),
                        _cm(e["position_error_smoothed_m"]),
                        _pct(e["force_error_smoothed"]),
                        _pct(e["wrong_link_rate"]),
                        _pct(e["unisolated_rate"]),
                        e["detect_delay_ms"],
                    ]
                )
        tables.append(
            _table(
                "target_pushes",
                "Numbers to beat, per push",
                [
                    "path",
                    "link",
                    "median position error [cm]",
                    "median force error [%]",
                    "10 ms average: position error [cm]",
                    "10 ms average: force error [%]",
                    "wrong link [%]",
                    "unisolated [%]",
                    "detection delay [ms]",
                ],
                rows,
            )
        )
    if "sensors" in ex:
        tables += sensor_tables(ex["sensors"])
    return tables


def _median(xs):
    a = [x for x in xs if x is not None]
    return float(np.median(a)) if a else None


def _levels(sw: dict, kind: str) -> list[tuple[float, dict]]:
    out = [(0.0, sw["baseline"])] if "baseline" in sw else []
    for key, r in sw.items():
        if key.startswith(kind + "/"):
            out.append((float(key.split("/", 1)[1]), r))
    return sorted(out, key=lambda x: x[0])


# ------------------------------------------------------------------------------------ markdown
def _direction(d) -> str:
    names = {0: ("back", "front"), 1: ("right", "left"), 2: ("below", "above")}
    k = int(np.argmax(np.abs(d)))
    # the push comes from the side it moves away from
    return names[k][0] if d[k] > 0 else names[k][1]


def fmt_cell(x) -> str:
    """How a table cell is printed."""
    if x is None:
        return "-"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return str(x)
    if isinstance(x, float):
        return f"{x:.4g}"
    return str(x)


def table_markdown(t: dict) -> str:
    lines = [f"<!-- table:{t['id']} -->", f"**{t['title']}**", ""]
    lines.append("| " + " | ".join(t["columns"]) + " |")
    lines.append("|" + "|".join(["---"] * len(t["columns"])) + "|")
    for r in t["rows"]:
        lines.append("| " + " | ".join(fmt_cell(c) for c in r) + " |")
    if t.get("note"):
        lines += ["", f"_{t['note']}_"]
    return "\n".join(lines) + "\n"


def parse_markdown_tables(md: str) -> dict[str, list[list[str]]]:
    """Table id -> rows of cell strings, read back from a report."""
    out = {}
    for m in re.finditer(r"<!-- table:(\S+) -->\n\*\*.*\*\*\n\n((?:\|.*\|\n)+)", md):
        lines = m.group(2).strip("\n").split("\n")
        out[m.group(1)] = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines[2:]]
    return out


def cell_matches(text: str, value) -> bool:
    """Whether a printed cell shows exactly the JSON value."""
    if value is None:
        return text == "-"
    if isinstance(value, bool):
        return text == ("yes" if value else "no")
    if isinstance(value, int | float):
        try:
            return math.isclose(float(text), float(value), rel_tol=1e-12, abs_tol=0.0)
        except ValueError:
            return False
    return text == str(value)


def _by_id(doc):
    return {t["id"]: t for t in doc["tables"]}


def render_markdown(doc: dict) -> str:
    """The whole EVALUATION.md from the JSON document."""
    meta = doc["meta"]
    t = _by_id(doc)
    plots = doc.get("plots", {})
    ex = doc["experiments"]
    out = []
    out.append("# proprioscope evaluation\n")
    out.append(
        "Generated by `python -m scenes.evaluate"
        + (" --quick" if meta["quick"] else "")
        + f" --workers {meta['workers']}` from commit `{meta['commit']}` "
        f"({meta['started_utc']}, {meta['wall_time_s']:.0f} s wall"
        + (
            f"; uncommitted at the start: {', '.join(meta['uncommitted_files'])}"
            if meta.get("uncommitted_files")
            else ""
        )
        + "). Every number in the tables "
        "below is copied from `evaluation.json` by the same function that writes this file "
        "(`scenes.evaluation.report.render_markdown`); `tests/test_evaluation.py` checks it. "
        "Method of Vorndamme, Schappler and Haddadin (ICRA 2017); paths: **jt** = "
        '`EstimatorConfig(method="jt")` (joint torques only), **F/T** = `method="auto"` '
        "(F/T segments where a sensor sees the part, joint torques elsewhere).\n"
    )
    if "ideal" in t:
        out.append("## 1. Ideal analysis (paper Sec. V-A, Fig. 2 and Fig. 3)\n")
        out.append(
            "Random configurations (nominal posture +- 0.3 rad per joint) and random pushing "
            "contacts on the outer collision surface, exact generalized forces and F/T readings, "
            "`estimator.ideal.run_ideal` (single: one contact; pair: two contacts on different "
            "bodies; manip: four end-effector wrenches plus one collision). RD = rank deficit "
            "6 Nc - rank(J) of the problem the true contacts pose: with RD > 0 the contacts are "
            "not separable from the data and the estimator flags them ambiguous.\n"
        )
        out.append(table_markdown(t["ideal"]))
        for name in plots.get("ideal", []):
            out.append(f"![{name}](plots/{name})\n")
    if "timeseries" in t:
        out.append("## 2. Time series of a short pulse (paper Sec. V-B)\n")
        out.append(
            "The paper's setting: observer at 1 kHz with K_O = 500, half-sine pulse of 20 ms "
            "(half of a 40 ms cycle), every threshold 0.001 N / N m, perfect sensors. "
            "**Floating** is the paper's free-space setting (no gravity, no floor). On the "
            "**standing** robot the 0.001 thresholds are not attainable: with exact data the "
            "residual on the base and the legs still exceeds 0.001 N / N m while the robot "
            "stands (unisolated base detections of ~0.1 N), so the standing rows carry "
            "spurious detections (`false alarms` counts alarm episodes in idle time) and "
            "long 'seen after the end' times. "
            "Variants: `jt` / `ft` with the default finite-difference acceleration (exact, "
            "one sample late), `*_observer_acc` with the paper's observer-based acceleration "
            "qdd_hat = M^-1 (tau - n + r). Detection delay counts from the first tick of "
            "contact to the tick at which the estimate is available; peak lag is the time "
            "between the true and the estimated force peaks; 'seen after the end' is how long "
            "an unexpected contact is still reported once the pulse is over.\n"
        )
        out.append(table_markdown(t["timeseries"]))
        for name in plots.get("timeseries", []):
            out.append(f"![{name}](plots/{name})\n")
    if "sensor_table" in t:
        out.append("## 3. Sensor table (paper Table II), measured\n")
        out.append(
            "Static ideal cases (not simulated): `StaticIsolator` on exact data at random "
            "configurations, thresholds 1e-3. Ground contacts are random 6D wrenches at the "
            "soles (known contacts); manipulation adds random wrenches at both hands (known "
            "contacts); collisions are random pushing forces on links outside the loaded end "
            "effectors' regions. *Detected*: every end effector reported and at least as many "
            "collision estimates as collisions; *isolated*: every collision matched within 1 cm; "
            "*identified*: isolated, every force within 5 % and no spurious contact. The jt "
            "path ignores F/T readings, so its row holds for every layout.\n"
        )
        out.append(table_markdown(t["sensor_table"]))
    if any(k.startswith("sweep_") for k in t):
        out.append("## 4. Past the paper: noise, model error, broken assumptions\n")
        sw = ex.get("sweeps", {})
        base = sw.get("baseline")
        if base is not None:
            links = ", ".join(p["link"] for p in base["spec"]["pushes"])
            out.append(
                f"TALOS standing (paper layout), pushes one after another on {links} "
                f"({base['spec']['pushes'][0]['duration_s']:g} s each), one run per level, the "
                "same trajectory fed to both paths. Thresholds: the estimator's adaptive "
                "thresholds (`adaptive_thresholds=True` with its default `threshold_sigma` and "
                "warm-up; the default fixed thresholds are the floor). The jt path runs on the "
                "same model loaded without F/T sensors (it ignores them; with sensors its "
                "adaptive thresholds do not update in jt mode). Scored ticks: 20 ms after onset. "
                "Noise is white Gaussian, one channel at a time (applied by "
                "`scenes.evaluation.dynamic`, because `scenes.NoiseConfig` does not separate "
                "F/T force / torque and base twist / joint velocities). Model error perturbs "
                "the estimator's copy of the model (every body's mass, rotational inertia "
                "alike, and centre of mass, seeded); friction is Coulomb friction loss on every "
                "MuJoCo joint, unknown to the estimator. A pull applies the force away from the "
                "surface at the push point; the added moment acts about world z at the contact. "
                f"False alarms are counted only in idle time after a "
                f"{base['spec']['warmup_s']:g} s warm-up, so their rates are coarse (see the "
                "idle-time column).\n"
            )
        for group, _ in SWEEP_GROUPS:
            tid = f"sweep_{group}"
            if tid in t:
                out.append(table_markdown(t[tid]))
        for name in plots.get("sweeps", []):
            out.append(f"![{name}](plots/{name})\n")
    if "adaptive" in t:
        out.append("## 5. Adaptive thresholds while standing with realistic noise\n")
        r = ex["adaptive"]["realistic"]
        out.append(
            f"{r['spec']['duration_s']:g} s of TALOS standing with realistic noise, idle (after "
            f"a {r['spec']['warmup_s']:g} s warm-up) until the pushes of section 4 start. "
            "`*_fixed`: the estimator's default fixed thresholds (joints 0.5 N m, base and "
            "segments 2 N / 0.5 N m); `*_adaptive`: `adaptive_thresholds=True`. Delay cost: "
            "median detection delay minus the noise-free baseline's (section 4, level 0).\n"
        )
        out.append(table_markdown(t["adaptive"]))
        for name in plots.get("adaptive", []):
            out.append(f"![{name}](plots/{name})\n")
    if "target" in t:
        out.append("## 6. Numbers to beat\n")
        runs = list(ex["target"].values())
        pushes = [p for r in runs for p in r["spec"]["pushes"]]
        errors = [x for r in runs for x in r["setup_errors"]]
        out.append(
            f"TALOS standing, paper layout, realistic noise, adaptive thresholds; "
            f"{len(pushes)} single pushes, each in a fresh simulation after a "
            f"{runs[0]['spec']['warmup_s']:g} s warm-up ({pushes[0]['duration_s']:g} s, "
            "40-60 N) on "
            + ", ".join(f"{p['link']} (from {_direction(p['direction'])})" for p in pushes)
            + ". Errors are per-tick estimates (no filtering); each push's median, then "
            "the median over the pushes. The '10 ms average' columns score a causal moving "
            "average of the matched estimates over the last 10 scored ticks instead (an "
            "output filter the estimator does not have; it would add ~5 ms of lag). "
            "'target met' judges the per-tick figures. The 'wrench filter' rows use the "
            "estimator's own first-order low-pass on the compensated F/T wrenches "
            "(`EstimatorConfig.wrench_filter_time`)."
            + (f" Setup problems: {'; '.join(errors)}." if errors else "")
            + "\n"
        )
        out.append(table_markdown(t["target"]))
        out.append(table_markdown(t["target_pushes"]))
    if "sensors" in t:
        out += sensor_markdown(t)
    out.append("## Reproduce\n")
    out.append(
        "```bash\n.venv/bin/python -m scenes.evaluate --workers 2 --out docs/evaluation   # full\n"
        ".venv/bin/python -m scenes.evaluate --quick --out /tmp/eval                     # quick\n"
        "```\n"
    )
    return "\n".join(out)


# ------------------------------------------------------------------------------------ plots
def make_plots(doc: dict, out_dir: Path) -> dict[str, list[str]]:
    """PNG figures of the dynamic experiments (the ideal ones come from ``run_ideal``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    ex = doc["experiments"]
    written: dict[str, list[str]] = {}
    if "ideal" in ex:
        written["ideal"] = sorted({p for r in ex["ideal"].values() for p in r["meta"]["plots"]})
    if "timeseries" in ex:
        names = []
        for mode, r in sorted(ex["timeseries"].items()):
            fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
            onset = r["variants"]["jt"]["events"][0]["onset_s"] or 0.0
            for ax, group in zip(axes, (("jt", "ft"), ("ft", "ft_observer_acc")), strict=True):
                first = True
                for name in group:
                    s = r["variants"][name].get("series")
                    if not s:
                        continue
                    t = (np.asarray(s["t"]) - onset) * 1e3
                    if first:
                        ax.plot(t, s["f_true"], "k-", lw=2, label="true |F|")
                        first = False
                    ax.plot(t, s["f_est"], ".-", ms=3, label=f"{name} estimated |F|")
                ax.set_xlim(-5, 40)
                ax.set_ylabel("force [N]")
                ax.legend(loc="upper right")
                ax.grid(alpha=0.3)
            axes[0].set_title(f"TALOS {mode}: half-sine pulse on arm_left_3_link, K_O = 500")
            axes[1].set_xlabel("time since contact onset [ms]")
            fig.tight_layout()
            name = f"timeseries_{mode}.png"
            save_figure(fig, out_dir / name, dpi=110)
            plt.close(fig)
            names.append(name)
        written["timeseries"] = names
    if "sweeps" in ex:
        names = []
        sw = ex["sweeps"]
        metrics = (
            ("position_error_median_m", 100.0, "median position error [cm]"),
            ("force_error_median", 100.0, "median force error [%]"),
            ("wrong_link_rate", 100.0, "wrong link [%]"),
            ("false_alarms_per_min", 1.0, "false alarms [1/min]"),
            ("false_alarm_tick_fraction", 100.0, "alarm time while idle [%]"),
        )
        for group, kinds in SWEEP_GROUPS:
            kinds = [k for k in kinds if any(x.startswith(k + "/") for x in sw)]
            if not kinds:
                continue
            fig, axes = plt.subplots(
                len(kinds), len(metrics), figsize=(20, 3.2 * len(kinds)), squeeze=False
            )
            for row, kind in enumerate(kinds):
                levels = _levels(sw, kind)
                x = [lv for lv, _ in levels]
                for col, (key, k, label) in enumerate(metrics):
                    ax = axes[row][col]
                    for m, style in (("jt", "o-"), ("ft", "s-")):
                        y = [r["variants"][m][key] for _, r in levels]
                        y = [np.nan if v is None else v * k for v in y]
                        ax.plot(x, y, style, label=METHOD_LABEL[m])
                    if kind not in ("pull",) and len(x) > 2:
                        ax.set_xscale("symlog", linthresh=min(v for v in x if v > 0))
                    ax.set_xlabel(SWEEP_UNITS[kind], fontsize=8)
                    ax.set_ylabel(label, fontsize=8)
                    ax.grid(alpha=0.3)
                    if row == 0 and col == 0:
                        ax.legend(fontsize=8)
            fig.tight_layout()
            name = f"sweep_{group}.png"
            save_figure(fig, out_dir / name, dpi=100)
            plt.close(fig)
            names.append(name)
        written["sweeps"] = names
    if "adaptive" in ex:
        r = ex["adaptive"]["realistic"]
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
        names_v = list(r["variants"])
        fa = [r["variants"][n]["false_alarms_per_min"] or 0.0 for n in names_v]
        dl = [r["variants"][n]["detect_delay_median_ms"] for n in names_v]
        axes[0].bar(names_v, fa)
        axes[0].set_ylabel("false alarms [1/min]")
        axes[0].set_yscale("symlog", linthresh=1.0)
        axes[0].axhline(1.0, color="r", lw=1, ls="--")
        axes[1].bar(names_v, [np.nan if d is None else d for d in dl])
        axes[1].set_ylabel("median detection delay [ms]")
        for ax in axes:
            ax.tick_params(axis="x", labelsize=8)
            ax.grid(alpha=0.3, axis="y")
        fig.tight_layout()
        save_figure(fig, out_dir / "adaptive.png", dpi=100)
        plt.close(fig)
        written["adaptive"] = ["adaptive.png"]
    return written


# ------------------------------------------------------------------- section 7: real sensors
SENSOR_CONDITIONS = (
    # key prefix, label, {path: (position [m], force, wrong link) targets}
    (
        "talos/push",
        "TALOS, noise + friction + offsets",
        {"jt": (0.02, 0.05, 0.05), "ft": (0.01, 0.03, None)},
    ),
    (
        "talos_base_twist/push",
        "TALOS, same + base twist noise 1e-3",
        {"jt": (0.03, None, None), "ft": (0.01, None, None)},
    ),
    ("g1/push", "G1 (no F/T), noise + friction + offsets", {"jt": (0.03, 0.08, None)}),
)


def _mean_of(values):
    """Mean of the values that are not None (None when there are none)."""
    xs = [float(x) for x in values if x is not None]
    return sum(xs) / len(xs) if xs else None


def _met(value, target) -> bool:
    return target is None or (value is not None and value <= target)


def sensor_tables(sx: dict) -> list[dict]:
    """Tables of the "real sensors" section from ``experiments["sensors"]``."""
    rows, per_push = [], []
    idle = sx.get("talos/idle")
    from .sensors import EXTRA_CONDITIONS  # (layout distal; jt without the leg pushes)

    for prefix, label, targets, *skip in SENSOR_CONDITIONS + EXTRA_CONDITIONS:
        keys = sorted((k for k in sx if k.startswith(prefix)), key=lambda k: int(k[len(prefix) :]))
        if not keys:
            continue
        runs = [sx[k] for k in keys]
        for name in runs[0]["variants"]:
            path, stage = name.split("_", 1)
            if skip and path not in targets:
                continue
            evs = [e for r in runs for e in r["variants"][name]["events"]]
            evs = [e for e in evs if not skip or e["link"] not in skip[0]]
            p = _median([e["position_error_median_m"] for e in evs])
            f = _median([e["force_error_median"] for e in evs])
            w = _median([e["wrong_link_rate"] for e in evs])
            target = targets.get(path)
            fa = None
            if prefix == "talos/push" and idle is not None and name in idle["variants"]:
                fa = idle["variants"][name]["false_alarms"]
            met = None
            if target is not None:
                met = _met(p, target[0]) and _met(f, target[1]) and _met(w, target[2])
                met = met and (fa is None or fa == 0)
            tgt = (
                ""
                if target is None
                else " / ".join(
                    [f"<= {100 * target[0]:g} cm"]
                    + ([f"<= {100 * target[1]:g} %"] if target[1] is not None else [])
                    + ([f"wrong <= {100 * target[2]:g} %"] if target[2] is not None else [])
                )
            )
            rows.append(
                [
                    label,
                    path,
                    stage,
                    len(evs),
                    sum(e["detect_delay_ms"] is not None for e in evs),
                    _cm(p),
                    _pct(f),
                    _pct(w),
                    _pct(_median([e["miss_rate"] for e in evs])),
                    _pct(_mean_of([e.get("silent_failure_rate") for e in evs])),
                    fa,
                    tgt,
                    None if met is None else ("yes" if met else "no"),
                ]
            )
            for e in evs if not skip else ():
                per_push.append(
                    [
                        label,
                        name,
                        e["link"],
                        _cm(e["position_error_median_m"]),
                        _pct(e["force_error_median"]),
                        _pct(e["wrong_link_rate"]),
                        _pct(e["miss_rate"]),
                        _pct(e.get("silent_failure_rate")),
                        e["detect_delay_ms"],
                    ]
                )
    tables = [
        _table(
            "sensors",
            "Real sensors: before (EstimatorConfig.noisy_sensors) and after (calibration from a "
            "separate recording; base-twist filter under base-twist noise); medians over the "
            "pushes of each push's median",
            [
                "condition",
                "path",
                "estimator",
                "pushes",
                "detected",
                "median position error [cm]",
                "median force error [%]",
                "wrong link [%]",
                "missed ticks [%]",
                "silent failures [%] (mean over pushes)",
                "false alarms in idle",
                "target",
                "target met",
            ],
            rows,
        ),
        _table(
            "sensors_pushes",
            "Real sensors, per push",
            [
                "condition",
                "estimator",
                "link",
                "median position error [cm]",
                "median force error [%]",
                "wrong link [%]",
                "missed ticks [%]",
                "silent failures [%]",
                "detection delay [ms]",
            ],
            per_push,
        ),
    ]
    cal_rows = []
    for key in sorted(k for k in sx if k.startswith("calibration_")):
        c = sx[key]
        cal_rows.append(
            [
                key.removeprefix("calibration_"),
                c.get("seconds"),
                c.get("samples"),
                c.get("smoothing_velocity"),
                c.get("residual_rms_before"),
                c.get("residual_rms_after"),
                _pct(c.get("explained")),
                c.get("wall_s"),
            ]
        )
    if cal_rows:
        tables.append(
            _table(
                "sensors_calibration",
                "Calibration fits (python -m estimator.calibrate's method on the recording)",
                [
                    "robot",
                    "recording [s]",
                    "samples",
                    "smoothing velocity [rad/s]",
                    "projected residual RMS before [N m]",
                    "after [N m]",
                    "variance explained [%]",
                    "fit wall time [s]",
                ],
                cal_rows,
            )
        )
    if idle is not None:
        tables.append(
            _table(
                "sensors_idle",
                "Real sensors: TALOS standing idle with noise, friction and offsets",
                ["estimator", "idle [s]", "false alarms", "false-alarm ticks [%]"],
                [
                    [
                        name,
                        v["idle_s"],
                        v["false_alarms"],
                        _pct(v["false_alarm_tick_fraction"]),
                    ]
                    for name, v in idle["variants"].items()
                ],
            )
        )
    return tables


def sensor_markdown(t: dict) -> list[str]:
    """The "real sensors" section of EVALUATION.md (tables already built)."""
    from .sensors import BASE_FILTER_TIME, FRICTION, OFFSETS

    out = ["## 7. Real sensors: friction, offsets, base-twist noise\n"]
    out.append(
        f"TALOS standing (paper layout) and G1 standing (no F/T sensors); MuJoCo joint "
        f"friction on every joint (Coulomb {FRICTION['coulomb']:g} N m as `frictionloss`, "
        f"viscous {FRICTION['viscous']:g} N m s/rad as `damping`), constant offsets "
        f"(std {OFFSETS['tau']:g} N m per joint torque, {OFFSETS['ft_force']:g} N / "
        f"{OFFSETS['ft_torque']:g} N m per F/T channel, the same offsets in every run of a "
        "robot) and `NoiseConfig.realistic()` noise. 'before': `EstimatorConfig.noisy_sensors()` "
        "(adaptive thresholds, 5 ms F/T wrench filter), feet as known contacts, no model of "
        "friction or offsets. 'after': the same plus the "
        "`Calibration` that `estimator.calibrate`'s method identified from a separate "
        "contact-free recording (standing, arms waving, another noise seed), and, in the "
        f"base-twist rows, `base_twist_filter_time = {BASE_FILTER_TIME:g}` s with the "
        "accelerometer. Single pushes as in section 6, each in a fresh simulation (the "
        "base-twist rows: torso, upper arm, thigh and pelvis); the idle run is 60 s of "
        "standing with the 'after' estimators (--quick: 3 s, all).\n"
    )
    from .sensors import NOTE

    out.append(NOTE)
    for tid in ("sensors", "sensors_idle", "sensors_calibration", "sensors_pushes"):
        if tid in t:
            out.append(table_markdown(t[tid]))
    return out
