"""Where a headless scenario run spends its time: CPU microseconds per tick for each part.

    python -m scenes bench [FILE.toml ...] [--all] [--duration S] [--rounds N] [--json OUT]

Each scenario runs twice through ``run_scenario``: once plain, for the real-time factor (simulated
time over the CPU time of the loop, and over its wall time), and once with every part of the
tick wrapped in a CPU timer (``time.process_time``), for the breakdown. With ``--rounds N`` the
plain runs are repeated, every scenario once per round (so a slow spell of a shared machine
falls on one round of every scenario rather than on every run of one), and the plain figures
are the best round's, with the median beside them. A part's figure is its exclusive time (its
timed children subtracted): "mj_step" is mj_step1 + mj_step2 (+ mj_rnePostConstraint),
"sim_step" the rest of ``Simulation.step`` (state copies, fall check), "bridge" the measurement
(state maps, noise, copies), "truth" the true external forces and contacts, "runner" the
scoring and trace recording, "loop" what is left of the loop (push scheduling, calls). The
timers' own cost, calibrated on a no-op, is taken out of each part, so the instrumented "sum"
should come close to the plain run.

A third run per round leaves the truth extraction and the scoring out (``true_tau_ext`` and the
scorer's tick become no-ops): its loop is the simulation (physics, controller, pushes, sensor
bridge) and the estimator only, what the speed target of the scenes names ("simulation plus
estimator"); "s+e" in the table. The figures are for this machine and its load at the time;
compare parts within one run, never assert on them.
"""

from __future__ import annotations

import contextlib
import statistics
import time
from collections import defaultdict

from . import runner as runner_mod
from . import simulation as simulation_mod
from .controller import StandingController
from .scenario import load_scenario, shipped_scenarios

PARTS = (
    "mj_step",
    "controller",
    "pushes",
    "bridge",
    "truth",
    "estimator",
    "sim_step",
    "runner",
    "loop",
)
DEFAULT_SCENARIOS = ("standing_still", "push_torso", "noisy_push", "table_torso", "fixed_arm_push")


class _Profiler:
    """Exclusive CPU time per part, over wrapped callables (active once the loop starts).

    ``calls[part]`` counts the timed calls of a part and ``nested[part]`` the timed calls made
    from inside it (their timers' cost lands in ``part``); "" stands for the untimed loop.
    """

    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self.nested: dict[str, int] = defaultdict(int)
        self.stack: list[list] = []
        self.active = False

    def wrap(self, part: str, fn, *, starts: bool = False):
        clock = time.process_time
        stack = self.stack

        def timed(*args, **kwargs):
            if starts:
                self.active = True
            if not self.active:
                return fn(*args, **kwargs)
            frame = [part, 0.0]
            stack.append(frame)
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = clock() - t0
                stack.pop()
                self.totals[part] += elapsed - frame[1]
                self.calls[part] += 1
                if stack:
                    stack[-1][1] += elapsed
                    self.nested[stack[-1][0]] += 1
                else:
                    self.nested[""] += 1

        return timed


def timer_overhead_us(n: int = 20000) -> tuple[float, float]:
    """CPU cost of the timers [us]: (inside, outside) per wrapped call.

    "inside" is what a wrapped no-op reports as its own time; "outside" is what a wrapped call
    adds to its caller's time beyond a plain call.
    """
    clock = time.process_time

    def noop():
        return None

    def loop_plain():
        for _ in range(n):
            noop()

    t0 = clock()
    loop_plain()
    plain = clock() - t0
    prof = _Profiler()
    prof.active = True
    child = prof.wrap("child", noop)

    def loop_timed():
        for _ in range(n):
            child()

    prof.wrap("parent", loop_timed)()
    inside = prof.totals["child"] / n
    outside = max(0.0, prof.totals["parent"] - plain) / n
    return inside * 1e6, outside * 1e6


class _MujocoProxy:
    """Stands in for the ``mujoco`` module inside ``scenes.simulation``: times the step calls."""

    STEP_CALLS = ("mj_step1", "mj_step2", "mj_rnePostConstraint")

    def __init__(self, module, prof: _Profiler) -> None:
        self._module = module
        for name in self.STEP_CALLS:
            setattr(self, name, prof.wrap("mj_step", getattr(module, name)))

    def __getattr__(self, name):
        return getattr(self._module, name)


@contextlib.contextmanager
def _instrumented(prof: _Profiler):
    """Wrap the parts of a tick in timers for the duration of the block."""
    from estimator import Estimator

    from .bridge import Bridge

    S = simulation_mod.Simulation
    patches = [
        (S, "step", "sim_step", {"starts": True}),
        (S, "_apply_pushes", "pushes", {}),
        (S, "_launch_impacts", "pushes", {}),
        (S, "add_push", "pushes", {}),
        (S, "measurement", "bridge", {}),
        (S, "true_tau_ext", "truth", {}),
        (S, "truth", "truth", {}),
        (S, "event_contact_rows", "truth", {}),
        (Bridge, "q_pin", "bridge", {}),
        (Bridge, "v_pin", "bridge", {}),
        (Bridge, "force_pin", "truth", {}),
        (StandingController, "torques", "controller", {}),
        (Estimator, "step", "estimator", {}),
        (runner_mod._Scorer, "tick", "runner", {}),
        (runner_mod._TraceBuffer, "add", "runner", {}),
    ]
    saved = []
    try:
        for owner, attr, part, kw in patches:
            orig = owner.__dict__[attr]
            saved.append((owner, attr, orig))
            setattr(owner, attr, prof.wrap(part, orig, **kw))
        saved.append((runner_mod, "_make_push", runner_mod._make_push))
        runner_mod._make_push = prof.wrap("pushes", runner_mod._make_push)
        saved.append((simulation_mod, "mujoco", simulation_mod.mujoco))
        simulation_mod.mujoco = _MujocoProxy(simulation_mod.mujoco, prof)
        yield
    finally:
        for owner, attr, orig in reversed(saved):
            setattr(owner, attr, orig)


@contextlib.contextmanager
def _unscored():
    """Truth extraction and scoring switched off for the duration of the block (the run's
    report then scores nothing; only its timing is used)."""
    S, Scorer = simulation_mod.Simulation, runner_mod._Scorer
    saved = [(S, "true_tau_ext", S.__dict__["true_tau_ext"]), (Scorer, "tick", Scorer.tick)]
    S.true_tau_ext = lambda self: None
    Scorer.tick = lambda self, m, e, true_tau: None
    try:
        yield
    finally:
        for owner, attr, orig in saved:
            setattr(owner, attr, orig)


def _sim_estimator_run(sc) -> float:
    """CPU microseconds per tick of one run without truth and scoring."""
    with _unscored():
        report = runner_mod.run_scenario(sc)
    return 1e6 * report["cpu_time_s"] / max(1, round(report["sim_time_s"] / sc.sim.dt))


def bench_scenario(path, duration: float | None = None, overhead=None) -> dict:
    """Plain and instrumented run of one scenario; per-part microseconds per tick.

    The timers' own cost (``overhead`` = ``timer_overhead_us()``) is taken out of each part.
    ``add_plain_run`` adds further plain runs to the figures.
    """
    inside, outside = timer_overhead_us() if overhead is None else overhead
    sc = load_scenario(path, duration=duration)
    plain = runner_mod.run_scenario(sc)
    sim_est = _sim_estimator_run(sc)
    prof = _Profiler()
    with _instrumented(prof):
        timed = runner_mod.run_scenario(sc)
    ticks = max(1, round(timed["sim_time_s"] / sc.sim.dt))
    us = {}
    for p in PARTS:
        if p != "loop":
            raw = 1e6 * prof.totals.get(p, 0.0)
            us[p] = max(0.0, raw - inside * prof.calls[p] - outside * prof.nested[p]) / ticks
    n_calls = sum(prof.calls.values())
    total_us = max(0.0, 1e6 * timed["cpu_time_s"] - (inside + outside) * n_calls) / ticks
    us["loop"] = max(0.0, total_us - sum(us.values()))
    row = {
        "scenario": sc.name,
        "ticks": ticks,
        "dt": sc.sim.dt,
        "us_per_tick": us,
        "instrumented_us_per_tick": total_us,
        "timed_calls_per_tick": n_calls / ticks,
        "passed": bool(plain["passed"] and timed["passed"]),
        "plain_runs": [_plain_figures(plain, ticks, sim_est)],
    }
    _summarise(row)
    return row


def _rtf(report: dict) -> float:
    """Simulated time over the CPU time of a run's loop."""
    cpu = report["cpu_time_s"]
    return report["sim_time_s"] / cpu if cpu else 0.0


def _plain_figures(report: dict, ticks: int, sim_estimator_us: float) -> dict:
    return {
        "us_per_tick": 1e6 * report["cpu_time_s"] / ticks,
        "rtf_cpu": _rtf(report),
        "rtf_wall": report["rtf"],
        "sim_estimator_us_per_tick": sim_estimator_us,
    }


def _summarise(row: dict) -> None:
    """The row's plain figures: the best run's (least CPU per tick), the median beside them;
    the same, separately, for the runs without truth and scoring."""
    runs = row["plain_runs"]
    best = min(runs, key=lambda r: r["us_per_tick"])
    row["plain_us_per_tick"] = best["us_per_tick"]
    row["rtf_cpu"], row["rtf_wall"] = best["rtf_cpu"], best["rtf_wall"]
    row["plain_us_per_tick_median"] = statistics.median(r["us_per_tick"] for r in runs)
    row["rtf_cpu_median"] = statistics.median(r["rtf_cpu"] for r in runs)
    sim_est = [r["sim_estimator_us_per_tick"] for r in runs]
    row["sim_estimator_us_per_tick"] = min(sim_est)
    row["sim_estimator_us_per_tick_median"] = statistics.median(sim_est)
    tick_us = 1e6 * row["dt"]  # simulated microseconds per tick
    row["rtf_sim_estimator"] = tick_us / row["sim_estimator_us_per_tick"]
    row["rtf_sim_estimator_median"] = tick_us / row["sim_estimator_us_per_tick_median"]


def add_plain_run(row: dict, path, duration: float | None = None) -> None:
    """One more plain run of the row's scenario, and one more without truth and scoring:
    the plain figures become the best run's (least CPU per tick), with the median of all runs
    beside them."""
    sc = load_scenario(path, duration=duration)
    plain = runner_mod.run_scenario(sc)
    row["passed"] = bool(row["passed"] and plain["passed"])
    row["plain_runs"].append(_plain_figures(plain, row["ticks"], _sim_estimator_run(sc)))
    _summarise(row)


def resolve(names) -> list[str]:
    """Scenario paths for shipped names or files."""
    shipped = {p.stem: str(p) for p in shipped_scenarios()}
    return [shipped.get(n, n) for n in names]


def format_table(rows: list[dict], overhead: tuple[float, float]) -> str:
    head = f"{'scenario':<18}" + "".join(f"{p:>11}" for p in PARTS)
    head += f"{'sum':>8}{'plain':>8}{'rtf cpu':>9}{'rtf med':>9}{'rtf wall':>9}"
    head += f"{'s+e':>7}{'rtf s+e':>9}{'s+e med':>9}"
    lines = ["CPU microseconds per tick (exclusive time per part, timer cost taken out)", head]
    for r in rows:
        us = r["us_per_tick"]
        line = f"{r['scenario']:<18}" + "".join(f"{us[p]:>11.1f}" for p in PARTS)
        line += f"{r['instrumented_us_per_tick']:>8.0f}{r['plain_us_per_tick']:>8.0f}"
        line += f"{r['rtf_cpu']:>9.2f}{r['rtf_cpu_median']:>9.2f}{r['rtf_wall']:>9.2f}"
        line += f"{r['sim_estimator_us_per_tick']:>7.0f}{r['rtf_sim_estimator']:>9.2f}"
        line += f"{r['rtf_sim_estimator_median']:>9.2f}"
        if not r["passed"]:
            line += "  (scenario FAILED)"
        lines.append(line)
    lines.append(
        f"timers: {overhead[0]:.2f} us inside + {overhead[1]:.2f} us outside per wrapped call, "
        "taken out of 'sum'; 'plain' is the uninstrumented run (the best of the rounds); rtf cpu "
        "= simulated time / CPU time of that run's loop, rtf med = the median over the rounds, "
        "rtf wall = the runner's figure; s+e = microseconds per tick of the run without truth "
        "and scoring (simulation plus estimator), rtf s+e its real-time factor (best round), "
        "s+e med the median"
    )
    return "\n".join(lines)
