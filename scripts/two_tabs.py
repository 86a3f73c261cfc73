"""Two browser tabs on one live app: how soon the second is live, and how far apart they run.

    python scripts/two_tabs.py [--mode pages|contexts|both] [--repeat N] [--seconds 30]
                               [--reference] [--shots DIR]

Each run starts the app as README's command does (``python -m app``, here on a free port) and
headless Debian chromium (software WebGL, as in the tests). Tab 1 is opened and waited for
until it is live; then tab 2 is opened and the script measures

- the time until tab 2 shows a running clock (the status line's "t = ... s" changed twice
  since the page loaded) and the time until it draws the robot (its first frame whose WebGL
  draw calls drew ROBOT_TRIANGLES triangles; after the lag window a screenshot checks that the
  pixels over the robot's torso differ from the sky);
- over the next --seconds: the lag between the simulated time the two tabs show (tab 1 minus
  tab 2, sampled every 0.1 s of wall time), each tab's clock updates and its longest stall,
  and its frame rate (animation frames per second).

For tab 2 it also prints when its milestones came (HTML, DOM, page loaded, websocket worker
started, first websocket message batch handled by the page, first animation frame, robot
drawn, first and third clock), what WebGL did until the robot was drawn (bytes uploaded,
shader programs linked and the time in those calls, draw calls per frame), each tab's median
frame interval and main-thread time per frame, and what a new websocket client is sent (bytes
and messages of the initial state plus 1 s of updates).

What a tab shows is recorded inside the page: a MutationObserver notes (wall clock, shown t)
each time the status text changes, and requestAnimationFrame callbacks are counted; both
pages share the machine's clock. "--mode pages" opens both tabs in one browser context,
"contexts" in two contexts of one browser, "both" runs each. --reference adds a websocket
client (no rendering) that records the time the server sends, so each tab's staleness is
printed too (it costs the server one more client). The load average (``uptime``) is printed
at the start and end of every run; medians over the runs close the output.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import re
import socket
import statistics
import subprocess
import sys
import threading
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from app.screenshot import CHROMIUM, CHROMIUM_ARGS  # noqa: E402

READY_TIMEOUT_S = 300.0
LIVE_TIMEOUT_S = 180.0
TIME_RE = re.compile(r"t = ([0-9]+\.[0-9]+) s")

ROBOT_TRIANGLES = 12_000  # a frame drawing this many triangles has drawn the robot (TALOS is
# drawn with ~24k, app.assets.DISPLAY_FACES; the floor and the arrows with ~5k)

# Runs in every page before its own scripts: a log of (Date.now(), shown t), the wall times of
# animation frames and of message batches from viser's websocket worker, and the time of the
# first frame whose WebGL draw calls drew ROBOT_TRIANGLES triangles.
RECORDER_JS = r"""
(() => {
  const pp = { log: [], frames: [], batches: [], robotAt: null, frameTris: 0,
    maxTris: 0, frameMs: [], gl: { bufferBytes: 0, bufferMs: 0, programs: 0, programMs: 0,
    draws: 0, drawsAtRobot: null } };
  window.__pp = pp;
  const raf = window.requestAnimationFrame.bind(window);
  window.requestAnimationFrame = (cb) => raf((ts) => {
    if (pp.frameTris >= ROBOT_TRIANGLES && pp.robotAt === null) {
      pp.robotAt = Date.now();
      pp.gl.drawsAtRobot = pp.gl.draws;
    }
    pp.maxTris = Math.max(pp.maxTris, pp.frameTris);
    pp.frameTris = 0;
    pp.gl.draws = 0;
    if (pp.frames.length < 200000) pp.frames.push(Date.now());
    const t0 = performance.now();
    cb(ts);
    if (pp.frameMs.length < 200000) pp.frameMs.push([Date.now(), performance.now() - t0]);
  });
  const P = WebGL2RenderingContext.prototype;
  const count = (name, tris) => {
    const f = P[name];
    P[name] = function (...a) {
      pp.frameTris += tris(a);
      pp.gl.draws += 1;
      return f.apply(this, a);
    };
  };
  const timed = (name, note) => {
    const f = P[name];
    P[name] = function (...a) {
      const t0 = performance.now();
      const r = f.apply(this, a);
      note(a, performance.now() - t0);
      return r;
    };
  };
  timed("bufferData", (a, ms) => {
    pp.gl.bufferBytes += a[1] && a[1].byteLength ? a[1].byteLength : 0;
    pp.gl.bufferMs += ms;
  });
  timed("linkProgram", (a, ms) => { pp.gl.programs += 1; pp.gl.programMs += ms; });
  timed("getProgramParameter", (a, ms) => { pp.gl.programMs += ms; });
  count("drawElements", (a) => a[1] / 3);
  count("drawArrays", (a) => a[2] / 3);
  count("drawElementsInstanced", (a) => (a[1] / 3) * a[4]);
  count("drawArraysInstanced", (a) => (a[2] / 3) * a[3]);
  const W = window.Worker;
  window.Worker = function (...args) {
    if (pp.workerAt === undefined) pp.workerAt = Date.now();
    const w = new W(...args);
    w.addEventListener("message", () => {
      if (pp.batches.length < 200000) pp.batches.push(Date.now());
    });
    return w;
  };
  window.Worker.prototype = W.prototype;
  const re = /t = ([0-9]+\.[0-9]+) s/;
  let last = null;
  const check = () => {
    const m = re.exec(document.body ? document.body.textContent : "");
    if (m && m[1] !== last) { last = m[1]; pp.log.push([Date.now(), parseFloat(m[1])]); }
  };
  const start = () => new MutationObserver(check).observe(
    document.documentElement, { subtree: true, childList: true, characterData: true });
  if (document.documentElement) start(); else document.addEventListener("readystatechange", start);
})();
""".replace("ROBOT_TRIANGLES", str(ROBOT_TRIANGLES))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def load_average() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load average {one:.2f}, {five:.2f}, {fifteen:.2f}"


class AppProcess:
    """`python -m app --port P` in a subprocess; ready when it prints its URL."""

    def __init__(self, port: int):
        self.port = port
        self.url = f"http://127.0.0.1:{port}"
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "app", "--port", str(port)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        self.lines: list[str] = []
        self.ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip())
            if "ready at" in line:
                self.ready.set()

    def wait_ready(self) -> float:
        t0 = time.time()
        while not self.ready.wait(0.2):
            if self.proc.poll() is not None:
                raise RuntimeError("the app exited:\n" + "\n".join(self.lines[-20:]))
            if time.time() - t0 > READY_TIMEOUT_S:
                raise RuntimeError("the app did not print its URL in time")
        return time.time() - t0

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)


class Reference:
    """A websocket client (no rendering) noting (wall ms, t) of each status text it gets."""

    def __init__(self, url: str):
        from app.wsclient import ScriptedClient

        self.client = ScriptedClient(url)
        self.client.connect()
        self.log: list[tuple[float, float]] = []
        self._stop = threading.Event()
        threading.Thread(target=self._poll, daemon=True).start()

    def _poll(self) -> None:
        last = None
        while not self._stop.is_set():
            m = TIME_RE.search(self.client.all_text())
            if m and m.group(1) != last:
                last = m.group(1)
                self.log.append((time.time() * 1e3, float(last)))
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self.client.close()


def shown_at(log, wall_ms: np.ndarray) -> np.ndarray:
    """The t a log (wall ms, t) showed at each wall time (nan before its first entry)."""
    if not log:
        return np.full(len(wall_ms), np.nan)
    w = np.array([e[0] for e in log])
    t = np.array([e[1] for e in log])
    i = np.searchsorted(w, wall_ms, side="right") - 1
    out = t[np.clip(i, 0, None)].astype(float)
    out[i < 0] = np.nan
    return out


def pp_state(page) -> dict:
    return page.evaluate("() => ({log: window.__pp.log, frames: window.__pp.frames.length})")


def live_state(page) -> tuple[float | None, float | None]:
    """(wall ms when the page's clock had changed twice since it loaded, i.e. runs; wall ms of
    its first frame that drew the robot), None for what has not happened yet."""
    log, robot_at = page.evaluate("() => [window.__pp.log, window.__pp.robotAt]")
    return (log[2][0] if len(log) >= 3 else None), robot_at


def robot_fraction(page) -> float:
    """Share of the pixels over the robot's torso (default camera: a patch just above the
    canvas centre, which the camera looks at) that differ from the background (the canvas'
    top-left corner, sky), in a screenshot."""
    from PIL import Image

    box = page.locator("canvas").first.bounding_box(timeout=60e3)
    if box is None:
        return 0.0
    png = page.screenshot(
        clip={"x": box["x"], "y": box["y"], "width": box["width"], "height": box["height"]},
        timeout=300e3,
    )
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), float)
    h, w = img.shape[:2]
    sky = np.median(img[5:25, 5:25].reshape(-1, 3), axis=0)
    cy, cx = h // 2, w // 2
    patch = img[cy - int(0.09 * h) : cy - int(0.01 * h), cx - int(0.012 * w) : cx + int(0.012 * w)]
    diff = np.abs(patch - sky).max(axis=2)
    return float((diff > 40).mean())


def wait_live(page, t_open: float, timeout_s: float = LIVE_TIMEOUT_S) -> tuple[float, float]:
    """(seconds from t_open until the page's clock runs, until it has drawn the robot); nan
    for what did not happen within timeout_s."""
    clock = robot = None
    deadline = t_open + timeout_s
    while time.time() < deadline and (clock is None or robot is None):
        try:
            clock, robot = live_state(page)
        except Exception as exc:  # a page still loading: try again
            if "Execution context was destroyed" not in str(exc):
                print(f"  (page check failed: {str(exc).splitlines()[0]})")
        time.sleep(0.2)
    return tuple(float("nan") if w is None else w / 1e3 - t_open for w in (clock, robot))


BREAKDOWN_JS = r"""
() => {
  const pp = window.__pp;
  const nav = performance.getEntriesByType("navigation")[0];
  const at = (ms) => (nav && ms > 0 ? performance.timeOrigin + ms : null);
  return {
    html: at(nav && nav.responseEnd),
    dom: at(nav && nav.domContentLoadedEventEnd),
    load: at(nav && nav.loadEventEnd),
    worker: pp.workerAt === undefined ? null : pp.workerAt,
    firstBatch: pp.batches.length ? pp.batches[0] : null,
    batchesToRobot: pp.robotAt === null ? null : pp.batches.filter((w) => w <= pp.robotAt).length,
    firstFrame: pp.frames.length ? pp.frames[0] : null,
    framesToRobot: pp.robotAt === null ? null : pp.frames.filter((w) => w <= pp.robotAt).length,
    robot: pp.robotAt,
    firstClock: pp.log.length ? pp.log[0][0] : null,
    clockRuns: pp.log.length >= 3 ? pp.log[2][0] : null,
    gl: pp.gl,
  };
}
"""


def breakdown(page, t_open: float) -> dict:
    """When tab 2's milestones happened [s after it was opened]: HTML received, DOM ready, page
    loaded (scripts run), first websocket message batch, first animation frame, first frame
    drawing the robot, first and third shown clock; what WebGL did until then (bytes uploaded
    with bufferData and the time in those calls, shader programs linked and the time in
    linkProgram/getProgramParameter, draw calls in the robot's first frame)."""
    b = page.evaluate(BREAKDOWN_JS)
    keys = (
        "html",
        "dom",
        "load",
        "worker",
        "firstBatch",
        "firstFrame",
        "robot",
        "firstClock",
        "clockRuns",
    )
    out = {k: (None if b[k] is None else b[k] / 1e3 - t_open) for k in keys}
    out["batches_to_robot"], out["frames_to_robot"] = b["batchesToRobot"], b["framesToRobot"]
    out["gl"] = b["gl"]
    return out


def frame_costs(page, w0: float, w1: float) -> dict:
    """Median wall interval between animation frames and median time spent in one frame's
    callbacks (main thread) [ms] over [w0, w1] (wall ms)."""
    frames, cost = page.evaluate(
        f"() => [window.__pp.frames.filter((w) => w >= {w0} && w <= {w1}),"
        f" window.__pp.frameMs.filter((e) => e[0] >= {w0} && e[0] <= {w1}).map((e) => e[1])]"
    )
    gaps = np.diff(frames) if len(frames) > 1 else np.array([np.nan])
    return {
        "frame_interval_ms": float(np.median(gaps)),
        "frame_callback_ms": float(np.median(cost)) if cost else float("nan"),
    }


def initial_state(url: str, timeout_s: float = 60.0) -> dict:
    """What a new client is sent before it can show the page: a websocket client's bytes and
    messages until it holds a status text with the clock and no new mesh has come for 1 s, and
    the time until its last mesh came [s]."""
    from app.wsclient import ScriptedClient

    c = ScriptedClient(url)
    t0 = time.time()
    c.connect()
    deadline = t0 + timeout_s
    meshes, last_mesh = -1, time.time()
    while time.time() < deadline:
        n = c.types["MeshMessage"]
        if n != meshes:
            meshes, last_mesh = n, time.time()
        if meshes > 0 and TIME_RE.search(c.all_text()) and time.time() - last_mesh > 1.0:
            break
        time.sleep(0.01)
    out = {
        "seconds": last_mesh - t0,
        "bytes": c.bytes_received,
        "messages": c.messages_received,
        "robot_nodes": len([n for n in c.scene_names if n.startswith("/robot/")]),
        "types": dict(c.types.most_common(6)),
    }
    c.close()
    return out


def summarize_tab(state: dict, w0: float, w1: float) -> dict:
    log = [e for e in state["log"] if w0 <= e[0] <= w1]
    walls = [e[0] for e in state["log"]]
    inside = [w for w in walls if w0 <= w <= w1]
    edges = [w0, *inside, w1]
    stall = max(np.diff(edges)) / 1e3 if len(edges) > 1 else (w1 - w0) / 1e3
    rate = (
        (log[-1][1] - log[0][1]) / ((log[-1][0] - log[0][0]) / 1e3)
        if len(log) >= 2 and log[-1][0] > log[0][0]
        else 0.0
    )
    return {"updates": len(log), "longest_stall_s": stall, "clock_rate": rate}


def one_run(mode: str, seconds: float, reference: bool, shots: str | None, run: int) -> dict:
    from playwright.sync_api import sync_playwright

    out: dict = {"mode": mode, "load_start": load_average()}
    print(f"run {run} ({mode}): {out['load_start']}", flush=True)
    app = AppProcess(free_port())
    ref = None
    try:
        out["app_ready_s"] = app.wait_ready()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=CHROMIUM, args=list(CHROMIUM_ARGS), headless=True
            )
            ctx1 = browser.new_context(viewport={"width": 1280, "height": 800})
            ctx1.add_init_script(RECORDER_JS)
            if mode == "contexts":
                ctx2 = browser.new_context(viewport={"width": 1280, "height": 800})
                ctx2.add_init_script(RECORDER_JS)
            else:
                ctx2 = ctx1
            if reference:
                ref = Reference(app.url)
            tab1 = ctx1.new_page()
            tab1.set_default_timeout(300e3)
            t_open1 = time.time()
            tab1.goto(app.url)
            out["tab1_clock_s"], out["tab1_robot_s"] = wait_live(tab1, t_open1)
            tab2 = ctx2.new_page()
            tab2.set_default_timeout(300e3)
            t_open2 = time.time()
            tab2.goto(app.url)
            out["tab2_clock_s"], out["tab2_robot_s"] = wait_live(tab2, t_open2)
            out["tab2_live_s"] = max(out["tab2_clock_s"], out["tab2_robot_s"])
            out["tab2_breakdown"] = breakdown(tab2, t_open2)
            w0 = time.time() * 1e3
            time.sleep(seconds)
            w1 = time.time() * 1e3
            out["tab1_frames"] = frame_costs(tab1, w0, w1)
            out["tab2_frames"] = frame_costs(tab2, w0, w1)
            out["initial_state"] = initial_state(app.url)
            s1, s2 = pp_state(tab1), pp_state(tab2)
            f1 = tab1.evaluate(f"() => window.__pp.frames.filter((w) => w >= {w0}).length")
            f2 = tab2.evaluate(f"() => window.__pp.frames.filter((w) => w >= {w0}).length")
            out["tab2_robot_pixels"] = robot_fraction(tab2)  # after the window: costs frames
            if shots:
                os.makedirs(shots, exist_ok=True)
                for name, tab in (("tab1", tab1), ("tab2", tab2)):
                    tab.screenshot(
                        path=os.path.join(shots, f"run{run}-{mode}-{name}.png"), timeout=300e3
                    )
            browser.close()
        grid = np.arange(w0, w1, 100.0)
        a, b = shown_at(s1["log"], grid), shown_at(s2["log"], grid)
        lag = a - b
        ok = np.isfinite(lag)
        out["lag_median_s"] = float(np.median(np.abs(lag[ok]))) if ok.any() else float("nan")
        out["lag_p95_s"] = float(np.percentile(np.abs(lag[ok]), 95)) if ok.any() else float("nan")
        out["lag_max_s"] = float(np.max(np.abs(lag[ok]))) if ok.any() else float("nan")
        for name, st, frames in (("tab1", s1, f1), ("tab2", s2, f2)):
            out[name] = summarize_tab(st, w0, w1)
            out[name]["fps"] = frames / ((w1 - w0) / 1e3)
        if ref is not None:
            r = shown_at(ref.log, grid)
            for name, shown in (("tab1", a), ("tab2", b)):
                behind = r - shown
                good = np.isfinite(behind)
                out[name]["behind_server_median_s"] = (
                    float(np.median(behind[good])) if good.any() else float("nan")
                )
            dt = (ref.client.bytes_received, ref.client.messages_received)
            out["reference_bytes"], out["reference_messages"] = dt
    finally:
        if ref is not None:
            ref.close()
        app.stop()
    out["load_end"] = load_average()
    print_run(out)
    return out


def print_run(r: dict) -> None:
    print(
        f"  app ready {r['app_ready_s']:.1f} s; tab 1 clock {r['tab1_clock_s']:.1f} s, robot "
        f"{r['tab1_robot_s']:.1f} s; tab 2 clock {r['tab2_clock_s']:.1f} s, robot "
        f"{r['tab2_robot_s']:.1f} s (screenshot: {100 * r['tab2_robot_pixels']:.0f} % of the "
        "torso patch is not sky)"
    )
    print(
        f"  lag tab1 - tab2: median {r['lag_median_s']:.2f} s, p95 {r['lag_p95_s']:.2f} s, "
        f"max {r['lag_max_s']:.2f} s"
    )
    for name in ("tab1", "tab2"):
        s = r[name]
        extra = (
            f", behind the server {s['behind_server_median_s']:.2f} s"
            if "behind_server_median_s" in s
            else ""
        )
        print(
            f"  {name}: {s['updates']} clock updates, longest stall {s['longest_stall_s']:.1f} s, "
            f"clock rate {s['clock_rate']:.2f} sim s / s, {s['fps']:.1f} frames/s{extra}"
        )
    if "tab2_breakdown" in r:
        b = r["tab2_breakdown"]

        def f(k):
            return "-" if b[k] is None else f"{b[k]:.1f}"

        g = b["gl"]
        print(
            f"  tab 2 after opening [s]: HTML {f('html')}, DOM {f('dom')}, loaded {f('load')}, "
            f"websocket worker started {f('worker')}, first message batch {f('firstBatch')}, "
            f"first frame {f('firstFrame')}, robot drawn "
            f"{f('robot')} ({b['frames_to_robot']} frames, {b['batches_to_robot']} batches), "
            f"first clock {f('firstClock')}, clock runs {f('clockRuns')}"
        )
        print(
            f"  tab 2 WebGL until then: {g['bufferBytes'] / 1e6:.1f} MB bufferData in "
            f"{g['bufferMs']:.0f} ms, {g['programs']} programs linked ({g['programMs']:.0f} ms in "
            f"link/status calls), {g['drawsAtRobot']} draw calls in the robot's first frame"
        )
        for name in ("tab1", "tab2"):
            fc = r[f"{name}_frames"]
            print(
                f"  {name} frames: median interval {fc['frame_interval_ms']:.0f} ms, median "
                f"callback time {fc['frame_callback_ms']:.0f} ms"
            )
        st = r["initial_state"]
        print(
            f"  a new websocket client has its last mesh after {st['seconds']:.2f} s; the initial "
            f"state and 1 s of updates: {st['bytes'] / 1e6:.2f} MB in {st['messages']} messages "
            f"({st['robot_nodes']} robot nodes; {st['types']})"
        )
    print(f"  {r['load_end']}", flush=True)


def median_of(runs: list[dict], key: str, sub: str | None = None) -> float:
    vals = [(r[key][sub] if sub else r[key]) for r in runs]
    vals = [v for v in vals if v is not None and np.isfinite(v)]
    return statistics.median(vals) if vals else float("nan")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mode", choices=("pages", "contexts", "both"), default="both")
    p.add_argument("--repeat", type=int, default=1, help="runs per mode")
    p.add_argument("--seconds", type=float, default=30.0, help="lag measured over [s]")
    p.add_argument("--reference", action="store_true", help="also a websocket client")
    p.add_argument("--shots", default=None, help="save each tab's final screenshot here")
    p.add_argument("--json", default=None, help="write every run's figures to this file")
    args = p.parse_args(argv)
    if not os.path.exists(CHROMIUM):
        print(f"needs Debian chromium at {CHROMIUM} (apt-get install chromium)", file=sys.stderr)
        return 2
    modes = ("pages", "contexts") if args.mode == "both" else (args.mode,)
    runs = []
    for _ in range(args.repeat):
        for mode in modes:
            runs.append(one_run(mode, args.seconds, args.reference, args.shots, len(runs) + 1))
    for mode in modes:
        rs = [r for r in runs if r["mode"] == mode]
        n_live = sum(1 for r in rs if np.isfinite(r["tab2_live_s"]))
        print(
            f"median over {len(rs)} run(s), {mode}: tab 2 live after "
            f"{median_of(rs, 'tab2_live_s'):.1f} s (clock {median_of(rs, 'tab2_clock_s'):.1f} s, "
            f"robot {median_of(rs, 'tab2_robot_s'):.1f} s; live in {n_live}/{len(rs)}); "
            f"lag median {median_of(rs, 'lag_median_s'):.2f} s, p95 "
            f"{median_of(rs, 'lag_p95_s'):.2f} s; fps tab1 {median_of(rs, 'tab1', 'fps'):.1f}, "
            f"tab2 {median_of(rs, 'tab2', 'fps'):.1f}; longest stall tab2 "
            f"{median_of(rs, 'tab2', 'longest_stall_s'):.1f} s"
        )
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(runs, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
