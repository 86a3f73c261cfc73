"""The live app: viser server + GUI panel + drawing thread around one simulation thread.

The server trusts no client value. A browser can send any value for any GUI element (viser
forwards it as is), so every value is checked here when it is used: choices against the
server's own lists (robot names, modes, layouts, profiles, durations, directions, shipped
scenario names; never a path), numbers clamped into their ranges; a refused value is put back
and the browser told why.
"""

from __future__ import annotations

import collections
import contextlib
import datetime as _dt
import io
import ipaddress
import logging
import os
import threading
import time

import numpy as np
import viser
import viser.uplot

from app import requests as rq
from app.accuracy_map import AccuracyOverlay
from app.assets import LinkMesh, display_meshes, load_urdf_meshes, merge_by_body
from app.backend import LAYOUTS, MODES, BackendConfig, robot_choices
from app.interaction import AIMS, DURATION_MODES, LIMITS, PROFILES, PushSettings, clamp
from app.metrics import ContactScore
from app.simloop import Frame, ScenarioProgress, SimLoop, SimProcess
from app.status import collision_detected, collision_force_n, estimates_markdown
from app.view import LEGEND_HEX, SceneView
from scenes import shipped_scenarios

log = logging.getLogger(__name__)

GUI_PERIOD_S = 0.25  # status text refresh period [s]
# The plots refresh less often and with fewer points: a browser redraws each plot's canvas in
# full, which on a software-rendering machine competes with the 3D view (scripts/two_tabs.py)
PLOT_PERIOD_S = 1.0
PLOT_POINTS = 200  # at most this many samples per plotted line (evenly thinned)
TRIM_PERIOD_S = 10.0  # how often freed heap memory is handed back to the OS [s]
PLOT_WINDOW_S = 10.0  # the plots show the last this many simulated seconds
RECORD_MAX_S = 60.0  # a recording stops by itself after this much wall time [s]
RECORD_MAX_MESSAGES = 60_000  # ... or this many scene messages (~20 MB of HTML)
NOTE_SECONDS = 5.0  # feedback notifications close by themselves


def _malloc_trim() -> None:
    """Return freed heap pages to the OS (glibc only). The server allocates and frees many
    short-lived buffers per frame (message encoding, numpy temporaries) from several threads;
    tracemalloc shows no growth of live Python objects while the resident size creeps up."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def is_loopback(host: str) -> bool:
    """Whether a bind address is reachable from this machine only."""
    if host in ("localhost", ""):
        return host == "localhost"
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure_warning(host: str, port: int) -> str:
    """What anyone on the network can do when the server listens beyond this machine ("" when
    it listens on loopback only)."""
    if is_loopback(host):
        return ""
    return (
        f"WARNING: listening on {host}:{port}: anyone who can reach this address can open the "
        "page and push the robot, reset or rebuild the simulation, play scenarios, record, and "
        "export recordings (files written under the recordings directory of this machine). "
        "There is no login. Use --host 127.0.0.1 to keep it on this machine."
    )


def scenario_names() -> dict[str, str]:
    """Shipped scenario file name -> path: the only scenarios a browser can start."""
    return {p.name: str(p) for p in shipped_scenarios()}


class _History:
    """Ring buffers for the live plots (drawing thread only).

    A sample is kept only when simulated time has moved on by at least ``window_s / n`` since
    the last kept one, so the n samples always span the whole window, whatever the rate the
    frames arrive at (at 1 kHz a ring of 400 frames would be 0.4 s wide), and a paused
    simulation never squeezes the axis to zero width. A kept sample holds each column's largest
    value since the last kept one (every plotted value is a magnitude, a count or 0/1), so a
    detection shorter than a sample still shows.
    """

    def __init__(self, n: int = 400, window_s: float = PLOT_WINDOW_S):
        self.t: collections.deque = collections.deque(maxlen=n)
        self.cols: dict[str, collections.deque] = {}
        self.n = n
        self.min_step_s = window_s / n
        self._pending: dict[str, float] = {}

    def push(self, t: float, values: dict[str, float]) -> None:
        if self.t and t < self.t[-1]:  # time went back (reset): start over
            self.clear()
        for k, v in values.items():
            v = float(v) if np.isfinite(v) else 0.0
            self._pending[k] = max(v, self._pending.get(k, v))
        if self.t and t < self.t[-1] + self.min_step_s:  # paused, or too soon after the last
            return
        values, self._pending = self._pending, {}
        self.t.append(t)
        for k, v in values.items():
            col = self.cols.get(k)
            if col is None:
                col = self.cols[k] = collections.deque([0.0] * (len(self.t) - 1), maxlen=self.n)
            col.append(v)
        for k, col in self.cols.items():
            if k not in values:
                col.append(0.0)

    def clear(self) -> None:
        self.t.clear()
        self.cols.clear()
        self._pending = {}

    def arrays(self, keys: list[str], window_s: float = PLOT_WINDOW_S) -> tuple[np.ndarray, ...]:
        """(t, *columns) of the last window_s seconds (zeros for unknown keys)."""
        t = np.asarray(self.t, float)
        keep = t >= t[-1] - window_s if len(t) else np.zeros(0, bool)
        out = [t[keep]]
        for k in keys:
            col = self.cols.get(k)
            out.append(np.asarray(col, float)[keep] if col is not None else np.zeros(keep.sum()))
        return tuple(out)


def _thinned(columns: tuple, n: int = PLOT_POINTS) -> tuple:
    """Every column at the same at most n evenly spaced samples, the last one kept, float32."""
    m = len(columns[0])
    keep = np.unique(np.linspace(0, m - 1, min(n, m)).round().astype(int))
    return tuple(np.asarray(c, np.float32)[keep] for c in columns)


def _seconds_axis(label: str) -> tuple:
    return (viser.uplot.Axis(label="t [s]"), viser.uplot.Axis(label=label))


PLOT_SCALES = {"x": viser.uplot.Scale(time=False)}


class App:
    """One viser server sharing one simulation among all connected browsers."""

    def __init__(
        self,
        config: BackendConfig | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        publish_hz: float = 50.0,
        scenario: str | None = None,
        verbose: bool = True,
        recordings_dir: str = "recordings",
        sim_in_process: bool = False,
    ):
        self.config = config or BackendConfig()
        # a URDF path for the robot may come from the command line only (never a browser)
        extra = () if self.config.robot in robot_choices() else (self.config.robot,)
        self.robot_options = robot_choices() + extra
        self.host, self.port = host, port
        banner = io.StringIO()
        with contextlib.redirect_stdout(banner):  # viser's banner: we print the URL when ready
            self.server = viser.ViserServer(host=host, port=port, verbose=verbose)
        self.server.gui.configure_theme(control_width="large", dark_mode=False)
        self.server.initial_camera.position = (2.3, 1.5, 1.5)
        self.server.initial_camera.look_at = (0.0, 0.0, 0.85)
        self.view = SceneView(self.server)
        # The simulation runs in its own process by default (see SimProcess); in_process keeps
        # it as a thread of this process (same interface).
        if sim_in_process:
            self.sim = SimLoop(self.config, publish_hz=publish_hz, extra_robots=extra)
        else:
            self.sim = SimProcess(self.config, publish_hz=publish_hz, extra_robots=extra)
        self.recordings_dir = recordings_dir
        self.warning = exposure_warning(host, port)
        self._stop = threading.Event()
        self._generation = -1
        self._chains: dict[str, np.ndarray] = {}
        self._draw_times: collections.deque = collections.deque(maxlen=200)
        self._draw_cost: collections.deque = collections.deque(maxlen=200)
        self._hist = _History()
        self._recorder = None
        self._finished_recorder = None
        self._record_started = 0.0
        self._record_last = 0.0
        self._last_gui = 0.0
        self._last_plot = 0.0
        self._fall_notified = False
        self._last_scores: list[ContactScore] = []
        self._last_trim = time.perf_counter()
        self._note_seen = 0
        self._syncing = False
        self._last_settings_sent = 0.0
        self._lock = threading.Lock()
        self.sim.start()
        self._build_gui()
        first = self.sim.latest()
        self._rebuild_scene(first)
        if first is not None:
            self._sync_controls(first)
        self.server.on_client_disconnect(self._on_disconnect)
        if scenario:
            self.sim.submit(rq.LoadScenario(path=scenario))
        self._thread = threading.Thread(target=self._draw_loop, name="draw-thread", daemon=True)
        self._thread.start()

    # ---- properties for tests and the soak command -----------------------------------------
    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    def stream_rate_hz(self) -> float:
        """Scene updates per second over the last ~200 drawn frames (measured)."""
        with self._lock:
            ts = list(self._draw_times)
        if len(ts) < 2 or ts[-1] <= ts[0]:
            return 0.0
        return (len(ts) - 1) / (ts[-1] - ts[0])

    def draw_cost_ms(self) -> float:
        with self._lock:
            c = list(self._draw_cost)
        return 1e3 * float(np.mean(c)) if c else 0.0

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sim.stop()
        self.server.stop()

    # ---- callbacks (enqueue only) ---------------------------------------------------------
    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        # A browser closing mid-drag ends its push (viser also sends a synthetic drag end).
        self.sim.submit(rq.DragEnd(client_id=client.client_id))

    def _on_link_click(self, event) -> None:
        link = event.target.name.rsplit("/", 1)[-1]
        self.sim.submit(
            rq.ClickPush(
                clicked_link=link,
                ray_origin_world=tuple(event.ray_origin),
                ray_direction_world=tuple(event.ray_direction),
                client_id=event.client_id,
            )
        )

    async def _on_link_drag(self, event) -> None:
        link = event.target.name.rsplit("/", 1)[-1]
        if event.phase == "end":
            self.sim.submit(rq.DragEnd(client_id=event.client_id))
        else:
            self.sim.submit(
                rq.DragUpdate(
                    client_id=event.client_id,
                    link=link,
                    grab_world=tuple(event.start_position),
                    pointer_world=tuple(event.end_position),
                )
            )

    def _tell(self, client, title: str, body: str) -> None:
        """A notification for one browser (all when client is None)."""
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            c.add_notification(title, body, auto_close_seconds=NOTE_SECONDS, with_close_button=True)

    def _guard_choice(self, handle, options: tuple[str, ...], default: str) -> None:
        """Put back a dropdown value that is not one of the server's own options."""
        last = {"value": handle.value if handle.value in options else default}

        def check(event) -> None:
            if handle.value in options:
                last["value"] = handle.value
                return
            bad = handle.value
            handle.value = last["value"]
            self._tell(
                event.client,
                f"{handle.label}: value refused",
                f"{bad!r} is not one of: {', '.join(options)}",
            )

        handle.on_update(check)

    def _guard_number(self, handle, name: str) -> None:
        """Clamp a number input into its range (LIMITS[name]) when a browser sends another."""

        def check(event) -> None:
            good = clamp(name, handle.value)
            if handle.value != good:
                handle.value = good

        handle.on_update(check)

    # ---- GUI -------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        cfg = self.config
        self.g_status = gui.add_markdown("starting...")
        if self.warning:
            gui.add_markdown(f"**{self.warning}**")
        self.g_event = gui.add_markdown(" ")
        self.g_fall = gui.add_button("Robot fell: reset", color="red", visible=False)
        self.g_fall.on_click(lambda _: self.sim.submit(rq.Reset()))
        tabs = gui.add_tab_group()

        with tabs.add_tab("Poke"):
            gui.add_markdown(
                "**Click** a link: it is pushed there, into the surface, for the duration below."
                "  \n**Ctrl/Cmd-drag** pushes along the drag (longer drag, larger force, capped)."
            )
            gui.add_markdown(legend_markdown())
            lo, hi = LIMITS["magnitude_n"]
            self.g_mag = gui.add_slider("Force [N]", min=lo, max=hi, step=1.0, initial_value=50.0)
            self.g_dur = gui.add_dropdown("Duration", DURATION_MODES, initial_value="hold")
            lo, hi = LIMITS["hold_s"]
            self.g_hold = gui.add_slider("Hold [s]", min=lo, max=hi, step=0.1, initial_value=2.0)
            self.g_profile = gui.add_dropdown("Profile", PROFILES, initial_value="step")
            self.g_aim = gui.add_dropdown("Direction", AIMS, initial_value="visible")
            lo, hi = LIMITS["drag_gain_n_per_m"]
            self.g_drag_gain = gui.add_slider(
                "Drag gain [N/m]", min=lo, max=hi, step=1.0, initial_value=300.0
            )
            self.g_clear = gui.add_button("Clear pushes")
            self.g_clear.on_click(lambda _: self.sim.submit(rq.ClearPushes()))
            self._guard_choice(self.g_dur, DURATION_MODES, "hold")
            self._guard_choice(self.g_profile, PROFILES, "step")
            self._guard_choice(self.g_aim, AIMS, "visible")
            self._guard_number(self.g_mag, "magnitude_n")
            self._guard_number(self.g_hold, "hold_s")
            self._guard_number(self.g_drag_gain, "drag_gain_n_per_m")
            for h in (
                self.g_mag,
                self.g_dur,
                self.g_hold,
                self.g_profile,
                self.g_aim,
                self.g_drag_gain,
            ):
                h.on_update(self._send_push_settings)

        with tabs.add_tab("Sim"):
            self.g_pause = gui.add_button("Pause")
            self.g_pause.on_click(lambda _: self._toggle_pause())
            self.g_step = gui.add_button("Single step (1 ms)")
            self.g_step.on_click(lambda _: self.sim.submit(rq.StepOnce(n=1)))
            self.g_reset = gui.add_button("Reset")
            self.g_reset.on_click(lambda _: self.sim.submit(rq.Reset()))
            lo, hi = LIMITS["speed"]
            self.g_speed = gui.add_slider(
                "Speed (slow motion)", min=lo, max=hi, step=0.05, initial_value=1.0
            )
            self._guard_number(self.g_speed, "speed")
            self.g_speed.on_update(lambda _: self.sim.submit(rq.SetSpeed(speed=self.g_speed.value)))
            self.g_robot = gui.add_dropdown(
                "Robot", self.robot_options, initial_value=_choice(cfg.robot, self.robot_options)
            )
            self.g_mode = gui.add_dropdown("Mode", MODES, initial_value=_choice(cfg.mode, MODES))
            layouts = tuple(dict.fromkeys((*LAYOUTS, cfg.sensors)))  # + a custom layout
            self.g_layout = gui.add_dropdown("F/T layout", layouts, initial_value=cfg.sensors)
            lo, hi = LIMITS["observer_gain"]
            self.g_gain = gui.add_number(
                "Observer gain K_O", initial_value=cfg.observer_gain, min=lo, max=hi
            )
            lo, hi = LIMITS["threshold_scale"]
            self.g_thr = gui.add_number(
                "Threshold scale", initial_value=cfg.threshold_scale, min=lo, max=hi, step=0.1
            )
            lo, hi = LIMITS["noise_scale"]
            self.g_noise = gui.add_number(
                "Sensor noise scale", initial_value=cfg.noise_scale, min=lo, max=hi, step=0.1
            )
            self._guard_choice(self.g_robot, self.robot_options, self.robot_options[0])
            self._guard_choice(self.g_mode, MODES, MODES[0])
            self._guard_choice(self.g_layout, LAYOUTS + ("custom",), "paper")
            self._guard_number(self.g_gain, "observer_gain")
            self._guard_number(self.g_thr, "threshold_scale")
            self._guard_number(self.g_noise, "noise_scale")
            self.g_apply = gui.add_button("Apply (rebuild)")
            self.g_apply.on_click(self._send_rebuild)
            names = tuple(scenario_names()) or ("(no scenario files)",)
            self.g_scen = gui.add_dropdown("Scenario", names, initial_value=names[0])
            self._guard_choice(self.g_scen, names, names[0])
            self.g_play = gui.add_button("Play scenario")
            self.g_play.on_click(self._play_scenario)

        with tabs.add_tab("View"):
            self.g_layers = {
                "robot": gui.add_checkbox("Robot meshes", True),
                "collision": gui.add_checkbox("Collision geometry (estimator)", False),
                "truth": gui.add_checkbox("True contacts (translucent purple)", True),
                "estimate": gui.add_checkbox("Estimates (solid blue)", True),
                "ft": gui.add_checkbox("F/T sensor wrenches (green)", False),
                "support": gui.add_checkbox("End-effector loads (feet, hands)", False),
                "labels": gui.add_checkbox("3D labels", False),
            }
            lo, hi = LIMITS["force_scale_m_per_n"]
            self.g_fscale = gui.add_slider(
                "Force scale [mm/N]", min=1e3 * lo, max=1e3 * hi, step=0.5, initial_value=3.0
            )
            for h in list(self.g_layers.values()) + [self.g_fscale]:
                h.on_update(lambda _: self._apply_layers())
            self.accuracy = AccuracyOverlay(gui, self.view)  # campaign map (app/accuracy_map.py)

        with tabs.add_tab("Share"):
            self.g_record = gui.add_button("Record")
            self.g_record.on_click(lambda _: self._toggle_record())
            self.g_export = gui.add_button("Export HTML", disabled=True)
            self.g_export.on_click(lambda ev: self._export(ev.client))
            self.g_export_note = gui.add_markdown(
                f"A recording stops by itself after {RECORD_MAX_S:.0f} s."
            )

        gui.add_markdown("**Estimates**")
        self.g_estimates = gui.add_markdown("none")
        gui.add_markdown("**Metrics**")
        self.g_metrics = gui.add_markdown("no push acting")
        self._plot_force = gui.add_uplot(
            data=(np.zeros(2), np.zeros(2), np.zeros(2)),
            series=(
                viser.uplot.Series(label="t [s]"),
                viser.uplot.Series(label="true [N]", stroke=LEGEND_HEX["truth"], width=3),
                viser.uplot.Series(label="estimated [N]", stroke=LEGEND_HEX["estimate"], width=2),
            ),
            title="Collision force (feet loads excluded)",
            scales=PLOT_SCALES,
            axes=_seconds_axis("N"),
            aspect=2.0,
        )
        self._plot_detect = gui.add_uplot(
            data=(np.zeros(2), np.zeros(2), np.zeros(2)),
            series=(
                viser.uplot.Series(label="t [s]"),
                viser.uplot.Series(label="collision detected", stroke="#d55e00", width=2),
                viser.uplot.Series(label="collisions", stroke="#000000", width=1.5),
            ),
            title="Collision detection",
            scales=PLOT_SCALES,
            axes=_seconds_axis("count"),
            aspect=2.5,
        )
        self._plot_resid = None

    def _toggle_pause(self) -> None:
        f = self.sim.latest()
        paused = not (f.paused if f else False)
        self.sim.submit(rq.SetPaused(paused=paused))
        self.g_pause.label = "Resume" if paused else "Pause"

    def _send_push_settings(self, event=None) -> None:
        if self._syncing:
            return
        s = PushSettings(
            magnitude_n=self.g_mag.value,
            duration_mode=self.g_dur.value,
            hold_s=self.g_hold.value,
            profile=self.g_profile.value,
            drag_gain_n_per_m=self.g_drag_gain.value,
            aim=self.g_aim.value,
        )
        client_id = event.client_id if event is not None and event.client_id is not None else -1
        self._last_settings_sent = time.perf_counter()
        self.sim.submit(rq.SetPushSettings(settings=s, client_id=client_id))

    def _send_rebuild(self, event) -> None:
        robot, mode, layout = self.g_robot.value, self.g_mode.value, self.g_layout.value
        for label, value, options in (
            ("Robot", robot, self.robot_options),
            ("Mode", mode, MODES),
            ("F/T layout", layout, LAYOUTS),
        ):
            if value not in options:
                self._tell(
                    event.client, "Not rebuilt", f"{label} {value!r}: valid: {', '.join(options)}"
                )
                return
        self.sim.submit(
            rq.Rebuild(
                robot=robot,
                mode=mode,
                sensors=layout,
                observer_gain=clamp("observer_gain", self.g_gain.value),
                threshold_scale=clamp("threshold_scale", self.g_thr.value),
                noise_scale=clamp("noise_scale", self.g_noise.value),
                client_id=event.client_id if event.client_id is not None else -1,
            )
        )

    def _play_scenario(self, event) -> None:
        path = scenario_names().get(self.g_scen.value)
        if path is None:
            self._tell(event.client, "No such scenario", f"{self.g_scen.value!r} is not shipped")
            return
        cid = event.client_id if event.client_id is not None else -1
        self.sim.submit(rq.LoadScenario(path=path, client_id=cid))

    def _apply_layers(self) -> None:
        lay = self.view.layers
        for k, h in self.g_layers.items():
            setattr(lay, k, bool(h.value))
        if not self._syncing:
            lay.force_scale_m_per_n = clamp("force_scale_m_per_n", self.g_fscale.value / 1e3)

    def _sync_controls(self, frame: Frame) -> None:
        """Make every control show the state that runs (after a rebuild or a scenario)."""
        cfg = frame.config
        st = frame.settings
        info = self.sim.robot
        self._syncing = True
        try:
            if cfg.robot not in self.g_robot.options:
                self.g_robot.options = tuple(self.g_robot.options) + (cfg.robot,)
            self.g_robot.value = cfg.robot
            self.g_mode.value = cfg.mode
            if cfg.sensors not in self.g_layout.options:
                self.g_layout.options = tuple(self.g_layout.options) + (cfg.sensors,)
            self.g_layout.value = cfg.sensors
            self.g_gain.value = float(cfg.observer_gain)
            self.g_thr.value = float(cfg.threshold_scale)
            self.g_noise.value = round(float(cfg.noise_scale), 3)
            if cfg.scenario is not None:
                name = os.path.basename(cfg.scenario)
                if name in self.g_scen.options:
                    self.g_scen.value = name
            if info is not None and info.ranges is not None:
                self.g_mag.max = info.ranges.click_max_n
                self.g_drag_gain.max = clamp(
                    "drag_gain_n_per_m", 4.0 * info.ranges.drag_gain_n_per_m
                )
            self._show_settings(st)
            self.g_step.label = f"Single step ({1e3 * cfg.dt:g} ms)"
            self.g_fscale.value = round(1e3 * self.view.layers.force_scale_m_per_n, 1)
        finally:
            self._syncing = False

    def _push_controls(self) -> tuple:
        return (
            self.g_mag.value,
            self.g_dur.value,
            self.g_hold.value,
            self.g_profile.value,
            self.g_aim.value,
            self.g_drag_gain.value,
        )

    def _show_settings(self, st: PushSettings) -> None:
        """Set the push controls to the settings in use (callers hold _syncing)."""
        self.g_mag.value = st.magnitude_n
        self.g_dur.value = st.duration_mode
        self.g_hold.value = st.hold_s
        self.g_profile.value = st.profile
        self.g_aim.value = st.aim
        self.g_drag_gain.value = st.drag_gain_n_per_m

    def _toggle_record(self, reason: str = "") -> None:
        with self._lock:
            if self._recorder is None and not reason:
                self._recorder = self.server.get_scene_serializer()
                self._record_started = self._record_last = time.perf_counter()
                self.g_record.label = "Stop recording"
                self.g_export.disabled = True
                self.g_export_note.content = (
                    f"recording... (stops by itself after {RECORD_MAX_S:.0f} s)"
                )
            elif self._recorder is not None:
                self._finished_recorder = self._recorder
                self._recorder = None
                self.g_record.label = "Record"
                self.g_export.disabled = False
                self.g_export_note.content = (
                    f"recording stopped{reason}; press Export HTML to download it"
                )

    def _recording_full(self) -> str:
        """Why the running recording must stop now ("" while it may go on)."""
        rec = self._recorder
        if rec is None:
            return ""
        if time.perf_counter() - self._record_started > RECORD_MAX_S:
            return f" after {RECORD_MAX_S:.0f} s (the limit)"
        if len(rec._messages) > RECORD_MAX_MESSAGES:  # viser keeps them in this list
            return f" at {RECORD_MAX_MESSAGES} scene messages (the limit)"
        return ""

    def export_recording(self, path: str | None = None) -> str | None:
        """Write the last finished recording as a self-contained HTML file; returns its path."""
        rec = self._finished_recorder
        if rec is None:
            return None
        os.makedirs(self.recordings_dir, exist_ok=True)
        if path is None:
            stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
            path = os.path.join(self.recordings_dir, f"proprioscope-{stamp}.html")
        from estimator.files import atomic_write

        with atomic_write(path, "w") as fh:  # whole or not at all
            fh.write(rec.as_html())
        return os.path.abspath(path)

    def _export(self, client) -> None:
        if self.g_export.disabled or self._finished_recorder is None:
            self.g_export_note.content = "nothing recorded yet: press Record first"
            return
        path = self.export_recording()
        if path is None:
            return
        self.g_export_note.content = f"exported: `{os.path.basename(path)}` (downloading)"
        if client is not None:
            with open(path, "rb") as fh:
                client.send_file_download(os.path.basename(path), fh.read(), save_immediately=True)

    # ---- drawing thread --------------------------------------------------------------------
    def _rebuild_scene(self, frame: Frame | None) -> None:
        robot = self.sim.robot
        visual, collision = robot_meshes(robot)
        self.view.build_robot(
            visual,
            collision,
            on_click=self._on_link_click,
            on_drag=self._on_link_drag,
            link_body=robot.link_body,
        )
        self.accuracy.rebuilt()
        if robot.ranges is not None:
            self.view.layers.fit_robot(robot.height_m, robot.ranges.click_default_n, robot.weight_n)
        self._chains = dict(robot.chains_v)
        self._hist.clear()
        self._last_scores = []  # metrics belong to the robot they were measured on
        if self._plot_resid is not None:
            self._plot_resid.remove()
        keys = list(self._chains)
        palette = ["#555555", "#d55e00", "#0072b2", "#009e73", "#cc79a7", "#e69f00", "#56b4e9"]
        self._resid_keys = keys
        self._plot_resid = self.server.gui.add_uplot(
            data=tuple(np.zeros(2) for _ in range(len(keys) + 1)),
            series=(viser.uplot.Series(label="t [s]"),)
            + tuple(
                viser.uplot.Series(label=k, stroke=palette[i % len(palette)], width=1.5)
                for i, k in enumerate(keys)
            ),
            title="Observer residual per chain (norm)",
            scales=PLOT_SCALES,
            axes=_seconds_axis("N, N m"),
            aspect=2.0,
        )
        if frame is not None:
            self._generation = frame.generation

    def _draw_loop(self) -> None:
        seq = 0
        while not self._stop.is_set():
            frame = self.sim.wait_frame(seq, timeout=0.2)
            if frame is None or frame.seq == seq:
                continue
            seq = frame.seq
            try:
                t0 = time.perf_counter()
                if frame.generation != self._generation:
                    self._rebuild_scene(frame)
                    self._sync_controls(frame)
                self.view.draw(frame)
                # send this frame's updates now: left to viser's 1/60 s windows, updates of two
                # frames drawn close together merge and a client sees fewer poses per second
                self.server.flush()
                with self._lock:
                    rec = self._recorder
                    if rec is not None:
                        now = time.perf_counter()
                        rec.insert_sleep(now - self._record_last)
                        self._record_last = now
                    self._draw_times.append(time.perf_counter())
                    self._draw_cost.append(time.perf_counter() - t0)
                full = self._recording_full()
                if full:
                    self._toggle_record(reason=full)
                self._record_history(frame)
                self._notify(frame)
                if time.perf_counter() - self._last_trim > TRIM_PERIOD_S:
                    self._last_trim = time.perf_counter()
                    _malloc_trim()
                if time.perf_counter() - self._last_gui > GUI_PERIOD_S:
                    self._last_gui = time.perf_counter()
                    self._update_gui(frame)
            except Exception:
                log.exception("drawing failed")

    def _notify(self, frame: Frame) -> None:
        """Show each new feedback note to the browser it is for (all for client -1)."""
        clients = self.server.get_clients()
        for note in frame.notes:
            if note.nid <= self._note_seen:
                continue
            self._note_seen = note.nid
            title = "Ignored" if "ignored" in note.text or "refused" in note.text else "Done"
            if note.client_id == -1:
                self._tell(None, title, note.text)
            elif note.client_id in clients:
                self._tell(clients[note.client_id], title, note.text)

    def _record_history(self, frame: Frame) -> None:
        est = frame.estimate
        ftrue = [c for c in frame.true_contacts if c.kind in ("push", "impactor")]
        vals = {
            "f_true": float(sum(np.linalg.norm(c.force_world) for c in ftrue)),
            "f_est": collision_force_n(est),
            "detected": 1.0 if collision_detected(est) else 0.0,
            "n_contacts": float(
                len([c for c in (est.contacts if est else []) if c.kind != "end_effector"])
            ),
        }
        if est is not None and est.tau_ext is not None:
            tau = est.tau_ext
            for k, idx in self._chains.items():
                vals["r_" + k] = float(np.linalg.norm(tau[idx])) if idx.size else 0.0
        self._hist.push(frame.t, vals)

    def _update_gui(self, frame: Frame) -> None:
        st = frame.settings
        shown = (st.magnitude_n, st.duration_mode, st.hold_s, st.profile, st.aim)
        if self._push_controls()[:5] != shown or self.g_drag_gain.value != st.drag_gain_n_per_m:
            # the simulation capped or refused a value: show what runs (a value sent a moment
            # ago may not have reached the simulation yet; it is shown again when it has)
            if time.perf_counter() - self._last_settings_sent > 2.0:
                self._syncing = True
                try:
                    self._show_settings(st)
                finally:
                    self._syncing = False
        clients = len(self.server.get_clients())
        state = "paused" if frame.paused else f"speed x{frame.speed:.2f}"
        t_txt = f"{frame.t:.3f}" if frame.paused else f"{frame.t:.2f}"
        lines = [
            f"**t = {t_txt} s** | RTF {frame.rtf:.2f} ({state}) | "
            f"stream {self.stream_rate_hz():.0f} Hz | step {frame.step_cost_us:.0f} us | "
            f"{clients} browser(s)",
        ]
        cfg = frame.config
        lines.append(
            f"{frame.robot_name}, {cfg.mode}, F/T layout `{cfg.sensors}`, "
            f"K_O = {cfg.observer_gain:g}"
        )
        if frame.scenario is not None:
            sp = frame.scenario
            lines.append(
                f"scenario **{sp.name}**: {min(frame.t, sp.duration):.2f} / {sp.duration:.2f} s"
                + (" (done)" if sp.done else "")
            )
        if frame.note:
            lines.append(f"_{frame.note.splitlines()[0]}_")
        self.g_status.content = "  \n".join(lines)
        push_txt = ", ".join(
            f"{p.link} {np.linalg.norm(p.force_world):.0f} N"
            for p in sorted(frame.pushes, key=lambda p: p.pid)
        )
        self.g_event.content = (
            f"Last: {frame.last_event or '-'}  \nPushes acting: {push_txt or 'none'}"
        )
        self.g_fall.visible = frame.fallen
        if frame.fallen and not self._fall_notified:
            self._fall_notified = True
            self._tell(None, "The robot fell", "Press 'Robot fell: reset'.")
        if not frame.fallen:
            self._fall_notified = False
        self.g_estimates.content = estimates_markdown(frame.estimate)
        if frame.scores:
            self._last_scores = frame.scores
            self.g_metrics.content = metrics_markdown(frame.scores)
        elif self._last_scores:
            self.g_metrics.content = "last push (ended):  \n" + metrics_markdown(self._last_scores)
        else:
            self.g_metrics.content = metrics_markdown([])
        if frame.scenario is not None and frame.scenario.done and not frame.scores:
            # the finished scenario's summary, unless a push is being scored right now
            self.g_metrics.content = summary_markdown(frame.scenario)
        if time.perf_counter() - self._last_plot < PLOT_PERIOD_S:
            return
        self._last_plot = time.perf_counter()
        t, ftrue, fest, det, ncon = self._hist.arrays(["f_true", "f_est", "detected", "n_contacts"])
        if len(t) >= 2:
            self._plot_force.data = _thinned((t, ftrue, fest))
            self._plot_detect.data = _thinned((t, det, ncon))
            if self._plot_resid is not None:
                keys = ["r_" + k for k in self._resid_keys]
                self._plot_resid.data = _thinned(self._hist.arrays(keys))


def legend_markdown() -> str:
    """The legend shown on the Poke tab (where one clicks)."""
    h = LEGEND_HEX
    return (
        f"<span style='color:{h['truth']}'>&#9673; translucent purple</span>: true push "
        f"(sleeve and ball)  \n"
        f"<span style='color:{h['estimate']}'>&#9679; solid blue</span>: estimate "
        f"(thin arrow, dot)  \n"
        f"<span style='color:{h['estimate']}'>&#9711; translucent blue ball</span>: best guess "
        f"(ambiguous data; radius = spread, faded arrow)  \n"
        f"<span style='color:{h['detected']}'>&#9632;</span> sky-blue link: collision isolated; "
        f"<span style='color:{h['unsure']}'>&#9632;</span> yellow link: detected, not isolable  \n"
        "faded sleeve: the last push"
    )


_DRAWN: dict[tuple, dict[str, LinkMesh]] = {}  # simplified visual meshes per URDF


def robot_meshes(robot) -> tuple[dict[str, LinkMesh], dict[str, LinkMesh]]:
    """Visual meshes of a RobotInfo, merged per rigid body and simplified for the browser
    (``assets.display_meshes``), and its collision meshes merged per rigid body."""
    key = (robot.urdf_path, tuple(robot.package_dirs), tuple(sorted(robot.link_body.items())))
    if key not in _DRAWN:
        visual = load_urdf_meshes(robot.urdf_path, tuple(robot.package_dirs), "visual")
        _DRAWN[key] = display_meshes(merge_by_body(visual, robot.link_body, robot.body_from_link))
    collision = {
        link: LinkMesh(link=link, vertices_link=v, faces=f, color=(150, 150, 150))
        for link, (v, f) in robot.collision_meshes.items()
    }
    return _DRAWN[key], merge_by_body(collision, robot.link_body, robot.body_from_link)


def _choice(value: str, options: tuple[str, ...]) -> str:
    return value if value in options else options[0]


def _score_cells(s: ContactScore) -> tuple[str, str, str, str]:
    pos = "-" if s.position_error_mm is None else f"{s.position_error_mm:.0f} mm"
    fe = "-" if s.force_error_pct is None else f"{s.force_error_pct:.0f} %"
    dd = "-" if s.detection_delay_ms is None else f"{s.detection_delay_ms:.0f} ms"
    return ("right" if s.link_ok else "wrong/none"), pos, fe, dd


def metrics_markdown(scores) -> str:
    """Metrics readout: link right/wrong, position error, force error, detection delay."""
    if not scores:
        return "no push acting"
    out = []
    for s in scores:
        link, pos, fe, dd = _score_cells(s)
        est = f"{s.force_est_n:.0f}" if s.force_est_n is not None else "-"
        out.append(
            f"- push on {s.link_true}: link {link} (est. {s.link_est or '-'}), position error "
            f"{pos}, force {est} / {s.force_true_n:.0f} N (error {fe}), detection delay {dd}"
        )
    return "  \n".join(out)


def summary_markdown(progress: ScenarioProgress) -> str:
    """End-of-run summary of a scenario: one row per event."""
    if not progress.events:
        return f"scenario {progress.name} done: no push or impact to score"
    rows = [
        f"**scenario {progress.name} done**  \n",
        "| event | true link | est. link | point | force | delay |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for name, s in progress.events:
        link, pos, fe, dd = _score_cells(s)
        rows.append(
            f"| {name} | {s.link_true} | {s.link_est or '-'} ({link}) | {pos} | {fe} | {dd} |"
        )
    return "\n".join(rows)


def run_forever(app: App) -> None:
    if app.warning:
        print(app.warning, flush=True)
    print(f"proprioscope app ready at {app.url}  (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        app.stop()


__all__ = ["App", "exposure_warning", "metrics_markdown", "run_forever", "summary_markdown"]
