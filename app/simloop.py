"""The simulation thread: the only owner of the simulation (and thus of MjData).

GUI callbacks put `app.requests` objects on `SimLoop.requests`; this thread drains them between
physics steps, steps simulation + estimator at dt in real time (or slower), and publishes an
immutable `Frame` at `publish_hz` for the drawing thread.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import math
import os
import queue
import threading
import time
import traceback
from collections.abc import Callable

import numpy as np
import pinocchio as pin
import trimesh

from app import requests as rq
from app.backend import (
    AppConfigError,
    BackendConfig,
    SensorView,
    SimBackend,
    TrueContactView,
    make_backend,
)
from app.interaction import (
    ForceRanges,
    PushCommand,
    PushSettings,
    clamp,
    click_push,
    drag_force,
    invalid_choices,
    pick_hit,
)
from app.metrics import ContactScore, score_push
from app.picking import nearest_surface_point, pick, ray_distance, surface_normal_at_hit
from app.status import collision_detected
from estimator.types import Estimate

log = logging.getLogger(__name__)

GRAZE_M = 0.03  # a click whose ray passes this close to a link's collision hull still pushes it
CATCH_UP_S = 0.5  # a real-time loop this far behind (a stall) catches up; further, it re-anchors
# Real time: step in bursts of this much wall time. Waking up for every 1 ms tick lets other
# processes run in between and evict the caches: a tick then costs up to twice as much CPU.
BURST_S = 0.01
NOTES_KEPT = 16  # feedback notes carried by each frame (each has an increasing id)
SUMMARY_PEAK_FRACTION = 0.9  # an event is scored where its true force is >= 90 % of its peak


@dataclasses.dataclass(frozen=True, kw_only=True)
class PushView:
    """A push the app applied: id, link, point_world (3,) [m], force_world (3,) [N], origin."""

    pid: int
    link: str
    point_world: np.ndarray
    force_world: np.ndarray
    origin: str  # "click" | "drag" | "scenario" | "api"
    client_id: int
    t_start: float
    t_end: float | None


@dataclasses.dataclass(frozen=True, kw_only=True)
class RobotInfo:
    """What the drawing side needs to know about the robot (picklable, no Pinocchio objects).

    Attributes:
        name: robot name.
        urdf_path: URDF file.
        package_dirs: package:// roots.
        link_names: URDF links.
        collision_meshes: link -> ((V, 3) vertices [m], (F, 3) faces), link frame; the geometry
            the estimator intersects with (or the raw URDF collision meshes for the stand-in).
        chains_v: chain name -> indices into v (nv,).
        sensor_names: F/T sensors in measurement order.
        link_body: link -> first link of its rigid body (links fixed to the same joint).
        body_from_link: link -> (4, 4) pose of the link frame in its body link's frame.
        weight_n: the robot's weight [N].
        height_m: height of its collision geometry at the start [m].
        ranges: push forces scaled to its weight.
    """

    name: str
    urdf_path: str
    package_dirs: tuple[str, ...]
    link_names: tuple[str, ...]
    collision_meshes: dict[str, tuple[np.ndarray, np.ndarray]]
    chains_v: dict[str, np.ndarray]
    sensor_names: tuple[str, ...]
    link_body: dict[str, str] = dataclasses.field(default_factory=dict)
    body_from_link: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    weight_n: float = 0.0
    height_m: float = 1.0
    ranges: ForceRanges | None = None


def chain_v_indices(robot) -> dict[str, np.ndarray]:
    """Chain name (``RobotModel.chains``) -> its indices into v (nv,)."""
    model = robot.model
    out: dict[str, np.ndarray] = {}
    for name, joints in robot.chains.items():
        idx: list[int] = []
        for j in joints:
            lo = model.joints[j].idx_v
            idx.extend(range(lo, lo + model.joints[j].nv))
        out[name] = np.asarray(idx, dtype=int)
    return out


def robot_height(pick_meshes: dict[str, trimesh.Trimesh], poses: dict[str, np.ndarray]) -> float:
    """Vertical extent [m] of the posed collision meshes."""
    zs = [
        (np.asarray(m.vertices, float) @ poses[k][:3, :3].T + poses[k][:3, 3])[:, 2]
        for k, m in pick_meshes.items()
        if k in poses
    ]
    if not zs:
        return 1.0
    z = np.concatenate(zs)
    return float(z.max() - min(z.min(), 0.0))


def robot_info(
    robot, pick_meshes: dict[str, trimesh.Trimesh], *, weight_n: float, height_m: float
) -> RobotInfo:
    """RobotInfo of an estimator RobotModel."""
    model = robot.model
    link_body: dict[str, str] = {}
    body_from_link: dict[str, np.ndarray] = {}
    first: dict[int, int] = {}
    for i, fr in enumerate(model.frames):
        if fr.type == pin.FrameType.BODY:
            first.setdefault(int(fr.parentJoint), i)
    for fr in model.frames:
        if fr.type != pin.FrameType.BODY:
            continue
        b = model.frames[first[int(fr.parentJoint)]]
        link_body[fr.name] = b.name
        body_from_link[fr.name] = (b.placement.inverse() * fr.placement).homogeneous
    return RobotInfo(
        name=str(robot.name),
        urdf_path=str(robot.urdf_path),
        package_dirs=tuple(str(p) for p in robot.package_dirs),
        link_names=tuple(robot.link_names),
        collision_meshes={
            k: (np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32))
            for k, m in pick_meshes.items()
        },
        chains_v=chain_v_indices(robot),
        sensor_names=tuple(sn.name for sn in robot.sensors),
        link_body=link_body,
        body_from_link=body_from_link,
        weight_n=weight_n,
        height_m=height_m,
        ranges=ForceRanges.for_weight(weight_n),
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class Note:
    """Feedback for one browser (or all, client_id -1): id increases with every note."""

    nid: int
    client_id: int
    text: str


@dataclasses.dataclass(frozen=True, kw_only=True)
class EndedPush:
    """The last push that ended, for the fading trace: its push and its end time [s]."""

    push: PushView
    t_end: float


@dataclasses.dataclass(frozen=True, kw_only=True)
class ScenarioProgress:
    """Scenario playback: name, duration [s], done, and per event its score (at the last
    publish where the event's true force was >= SUMMARY_PEAK_FRACTION of its peak)."""

    name: str
    duration: float
    done: bool
    events: tuple[tuple[str, ContactScore], ...]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Frame:
    """Everything the drawing thread needs, copied out of the simulation thread.

    Attributes:
        seq: publish counter.
        generation: increments when the robot/simulation is rebuilt.
        t: simulated time [s].
        rtf: simulated seconds per wall second over the last ~1 s (physics ticks stepped, so a
            reset does not disturb it).
        speed: requested slow-motion factor.
        paused, fallen: states.
        note: backend note (stand-in warning) or the last error.
        robot_name: robot key.
        link_poses_world: link -> (4, 4) homogeneous pose in the world [m].
        true_contacts: true contacts (pushes and environment contacts).
        pushes: pushes applied by the app that are still acting.
        estimate: the estimator's latest Estimate (or None).
        sensors_world: sensor name -> (4, 4) pose of the sensor frame in the world.
        scores: metrics per active push.
        notes: the last feedback notes (see Note).
        settings: the push settings in use (clamped, capped to the robot).
        last_ended: the last push that ended (fading trace), or None.
        scenario: scenario playback state, or None in free play.
        step_cost_us: mean wall cost of one sim+estimator step [us].
        last_event: human-readable result of the last request (e.g. "push on arm_left_4_link").
        config: the backend configuration in use.
        robot_info: set on the first frame after a (re)build, else None.
        env: environment bodies (tables, impactors) for drawing.
        push_count: pushes applied since the app started (all origins).
        steps: physics ticks stepped since the loop started (resets and rebuilds included).
        wall: ``time.perf_counter()`` of the simulation when it published the frame [s].
    """

    seq: int
    generation: int
    t: float
    rtf: float
    speed: float
    paused: bool
    fallen: bool
    note: str
    robot_name: str
    link_poses_world: dict[str, np.ndarray]
    true_contacts: list[TrueContactView]
    pushes: list[PushView]
    estimate: Estimate | None
    sensors_world: dict[str, np.ndarray]
    scores: list[ContactScore]
    step_cost_us: float
    last_event: str
    config: BackendConfig
    robot_info: RobotInfo | None = None
    env: list = dataclasses.field(default_factory=list)
    push_count: int = 0
    steps: int = 0
    wall: float = 0.0
    notes: tuple[Note, ...] = ()
    settings: PushSettings = dataclasses.field(default_factory=PushSettings)
    last_ended: EndedPush | None = None
    scenario: ScenarioProgress | None = None

    def __reduce__(self):
        # the poses travel as one (L, 4, 4) array: a dict of L small arrays pickles ~10x slower
        state = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        poses = state.pop("link_poses_world")
        names = tuple(poses)
        stacked = np.array(list(poses.values()), dtype=float).reshape(len(names), 4, 4)
        return (_unpack_frame, (state, names, stacked))


def _unpack_frame(state: dict, names: tuple, stacked: np.ndarray) -> Frame:
    return Frame(**state, link_poses_world=dict(zip(names, stacked, strict=True)))


class _FrameSource:
    """Request queue and latest-frame access shared by SimLoop and SimProcess.

    Subclasses own ``requests`` (a queue), ``_frame`` and ``_cond`` (a Condition notified when a
    new frame is published).
    """

    def submit(self, request: rq.Request) -> None:
        """Queue a request for the simulation (safe from any thread)."""
        self.requests.put(request)

    def latest(self) -> Frame | None:
        return self._frame

    def wait_frame(self, after_seq: int, timeout: float = 1.0) -> Frame | None:
        """Block until a frame newer than after_seq is published (or timeout)."""
        with self._cond:
            self._cond.wait_for(
                lambda: self._frame is not None and self._frame.seq > after_seq, timeout
            )
            return self._frame


class SimLoop(_FrameSource):
    """Owns the backend; steps it in real time in its own thread."""

    def __init__(
        self,
        config: BackendConfig | None = None,
        *,
        publish_hz: float = 50.0,
        backend_factory: Callable[[BackendConfig], SimBackend] = make_backend,
        realtime: bool = True,
        frame_sink: Callable[[object], None] | None = None,
        extra_robots: tuple[str, ...] = (),
    ):
        self.config = config or BackendConfig()
        self.publish_hz = publish_hz
        self.realtime = realtime
        self.requests: queue.Queue = queue.Queue()
        self._factory = backend_factory
        self._sink = frame_sink
        self._robot_info: RobotInfo | None = None
        self._info_pending = False
        self._frame: Frame | None = None
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread: threading.Thread | None = None
        self._extra_robots = tuple(extra_robots)
        # Simulation-thread state (never read from other threads).
        self._backend: SimBackend | None = None
        self._generation = 0
        self._seq = 0
        self._paused = False
        self._speed = 1.0
        self._settings = PushSettings()
        self._pushes: dict[int, PushView] = {}
        self._drags: dict[int, int] = {}  # client id -> push id
        self._detect_time: dict[int, float] = {}
        self._last_event = ""
        self._error = ""
        self._pick_meshes: dict[str, trimesh.Trimesh] = {}
        self._rtf_window: collections.deque = collections.deque(maxlen=64)
        self._cost_window: collections.deque = collections.deque(maxlen=64)
        self._source_pid: dict[str, int] = {}
        self._next_end = -math.inf  # earliest t_end of the timed pushes (-inf: recompute)
        self._notes: collections.deque[Note] = collections.deque(maxlen=NOTES_KEPT)
        self._note_id = 0
        self._ranges: ForceRanges | None = None
        self._last_ended: EndedPush | None = None
        self._event_best: dict[str, tuple[float, ContactScore]] = {}
        self.stats = {"steps": 0, "frames": 0, "requests": 0}

    # ---- public, thread-safe -------------------------------------------------------------
    def start(self, timeout: float = 120.0) -> None:
        self._thread = threading.Thread(target=self._run, name="sim-thread", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError("simulation thread did not start")
        if self._error and self._frame is None:
            raise RuntimeError(self._error)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    @property
    def robot(self) -> RobotInfo | None:
        """RobotInfo of the robot being simulated."""
        return self._robot_info

    # ---- simulation thread ---------------------------------------------------------------
    def _build(self, config: BackendConfig) -> None:
        backend = self._factory(config.checked(self._extra_robots))
        self._backend = backend
        self.config = backend.config
        self._generation += 1
        self._pushes.clear()
        self._drags.clear()
        self._detect_time.clear()
        self._source_pid.clear()
        self._last_ended = None
        self._event_best.clear()
        robot = backend.robot
        self._next_end = -math.inf
        self._pick_meshes = dict(robot.collision.link_meshes())
        height = robot_height(self._pick_meshes, backend.link_poses())
        self._robot_info = robot_info(
            robot, self._pick_meshes, weight_n=backend.weight_n, height_m=height
        )
        self._ranges = self._robot_info.ranges
        # forces follow the robot: its defaults, the panel's other choices kept
        self._settings = self._ranges.settings(self._settings)
        self._info_pending = True

    def _note(self, text: str, client_id: int = -1) -> None:
        """Feedback for one browser (client_id) or all (-1); also the last event."""
        self._note_id += 1
        self._notes.append(Note(nid=self._note_id, client_id=client_id, text=text))
        self._last_event = text

    def _run(self) -> None:
        try:
            self._build(self.config)
        except Exception:
            self._error = traceback.format_exc()
            log.error(self._error)
            if self._sink is not None:
                self._sink(("error", self._error))
            self._ready.set()
            return
        self._publish()
        self._ready.set()
        dt = self._backend.dt
        wall_ref = time.perf_counter()
        steps_ref = 0
        next_pub = wall_ref
        while not self._stop.is_set():
            if self._drain():
                wall_ref, steps_ref = time.perf_counter(), 0
                dt = self._backend.dt
            now = time.perf_counter()
            burst = 1
            if self._paused:
                due = 0
                wall_ref, steps_ref = now, 0
            elif self.realtime:
                due = int((now - wall_ref) * self._speed / dt) - steps_ref
                backlog = int(CATCH_UP_S / dt)
                if due > backlog:  # further behind than a stall: give up catching up, re-anchor
                    wall_ref, steps_ref = now - backlog * dt / self._speed, 0
                    due = backlog
                burst = min(20, max(1, int(BURST_S * self._speed / dt)))
                due = min(due, 20) if due >= burst else 0
            else:
                due = 20
            if due > 0:
                t0 = time.perf_counter()
                done = 0
                while done < due:
                    self._step_once()
                    done += 1
                    if time.perf_counter() >= next_pub:  # never let a batch delay a frame
                        break
                steps_ref += done
                self._cost_window.append(((time.perf_counter() - t0) / done) * 1e6)
            now = time.perf_counter()
            if now >= next_pub:
                self._publish()
                next_pub = max(next_pub + 1.0 / self.publish_hz, now)
            elif due <= 0:
                wait = min(next_pub - now, burst * dt / self._speed)
                time.sleep(max(wait, 0.0002))

    def _step_once(self) -> None:
        """One physics tick plus the app's bookkeeping (kept O(active pushes), usually O(1))."""
        b = self._backend
        try:
            b.step()
        except Exception:
            self._error = "simulation step failed:\n" + traceback.format_exc(limit=3)
            log.error(self._error)
            self._paused = True
            return
        self.stats["steps"] += 1
        started = b.take_started_pushes()
        if started:
            for sp in started:
                self._pushes[sp.pid] = PushView(
                    pid=sp.pid,
                    link=sp.link,
                    point_world=sp.point_world,
                    force_world=sp.force_world,
                    origin="scenario",
                    client_id=-1,
                    t_start=sp.t_start,
                    t_end=sp.t_end,
                )
                self._source_pid[sp.name] = sp.pid
            self._next_end = -math.inf
        pushes = self._pushes
        if not pushes:
            return
        t = b.time
        if t >= self._next_end:
            for pid, pv in list(pushes.items()):
                if pv.t_end is not None and t >= pv.t_end:
                    pushes.pop(pid, None)
                    self._detect_time.pop(pid, None)
                    b.remove_push(pid)
                    self._last_ended = EndedPush(push=pv, t_end=t)
            ends = [pv.t_end for pv in pushes.values() if pv.t_end is not None]
            self._next_end = min(ends) if ends else math.inf
        detect = self._detect_time
        if len(detect) < len(pushes):  # a push still waits for its first detection
            if collision_detected(b.estimate):
                for pid, pv in pushes.items():
                    if pid not in detect and t >= pv.t_start:
                        detect[pid] = t - pv.t_start

    def _add_push(self, cmd: PushCommand, *, origin: str, client_id: int) -> int:
        b = self._backend
        pid = b.add_push(cmd)
        self.stats["pushes"] = self.stats.get("pushes", 0) + 1
        t0 = b.time
        self._pushes[pid] = PushView(
            pid=pid,
            link=cmd.link,
            point_world=np.asarray(cmd.point_world, float),
            force_world=np.asarray(cmd.force_world, float),
            origin=origin,
            client_id=client_id,
            t_start=t0,
            t_end=None if cmd.duration_s is None else t0 + cmd.duration_s,
        )
        self._next_end = -math.inf
        return pid

    def _remove_push(self, pid: int) -> None:
        pv = self._pushes.pop(pid, None)
        if pv is not None:
            self._last_ended = EndedPush(push=pv, t_end=self._backend.time)
        self._detect_time.pop(pid, None)
        self._backend.remove_push(pid)

    def _poses(self) -> dict[str, np.ndarray]:
        """URDF link -> (4, 4) world pose of the last tick."""
        return self._backend.link_poses()

    def _click_normal(self, link: str, req: rq.ClickPush) -> np.ndarray | None:
        """Outward normal (world) of the clicked link's collision surface under the ray."""
        mesh = self._pick_meshes.get(link)
        pose = self._poses().get(link)
        if mesh is None or pose is None:
            return None
        return surface_normal_at_hit(mesh, pose, req.ray_origin_world, req.ray_direction_world)

    def _resolve_click(self, req: rq.ClickPush) -> tuple[str | None, np.ndarray | None]:
        link, point = self._backend.ray_cast(req.ray_origin_world, req.ray_direction_world)
        if link is not None and link not in self._pick_meshes and link not in self._link_set():
            link = None
        fallback = None
        if link is None and req.clicked_link is not None:
            poses = self._poses()
            own, own_pt = pick(
                self._pick_meshes, poses, req.ray_origin_world, req.ray_direction_world
            )
            if own is not None:
                return own, own_pt
            mesh = self._pick_meshes.get(req.clicked_link)
            if mesh is not None and req.clicked_link in poses:
                fallback = nearest_surface_point(
                    mesh, poses[req.clicked_link], req.ray_origin_world, req.ray_direction_world
                )
                if ray_distance(fallback, req.ray_origin_world, req.ray_direction_world) > GRAZE_M:
                    fallback = None  # the ray passes nowhere near the link: not a graze
        return pick_hit(req.clicked_link, link, point, fallback)

    def _link_set(self) -> set[str]:
        return set(self._backend.robot.link_names)

    def _drain(self) -> bool:
        """Apply queued requests; returns True if the simulation was rebuilt or reset."""
        rebuilt = False
        requests = self.requests
        while True:
            if requests.empty():  # cheap; an exception per loop pass is not
                return rebuilt
            try:
                req = requests.get_nowait()
            except queue.Empty:
                return rebuilt
            self.stats["requests"] += 1
            try:
                rebuilt |= self._apply(req)
            except Exception as exc:
                self._last_event = f"request {type(req).__name__} failed: {exc}"
                log.exception("request failed")

    def _apply(self, req) -> bool:
        b = self._backend
        if isinstance(req, rq.ClickPush):
            if not _finite3(req.ray_origin_world, req.ray_direction_world):
                self._note("click ignored: the ray is not finite", req.client_id)
                return False
            link, point = self._resolve_click(req)
            normal = self._click_normal(link, req) if link is not None else None
            cmd = click_push(
                link, point, req.ray_direction_world, self._settings, self._link_set(), normal
            )
            if cmd is None:
                why = (
                    "the force is set to 0 N"
                    if link is not None and self._settings.magnitude_n <= 0.0
                    else "the click missed the robot's collision geometry; click on a link"
                )
                self._note(f"click ignored: {why}", req.client_id)
                return False
            self._add_push(cmd, origin="click", client_id=req.client_id)
            self._note(
                f"push on {cmd.link}: {np.linalg.norm(cmd.force_world):.0f} N "
                + ("until cleared" if cmd.duration_s is None else f"for {cmd.duration_s:g} s"),
                req.client_id,
            )
        elif isinstance(req, rq.ApplyPush):
            if req.command.link not in self._link_set():
                self._note(f"unknown link {req.command.link!r}: ignored", req.client_id)
                return False
            self._add_push(req.command, origin="api", client_id=req.client_id)
            self._last_event = f"push on {req.command.link}"
        elif isinstance(req, rq.DragUpdate):
            if not _finite3(req.grab_world, req.pointer_world):
                self._note("drag ignored: its points are not finite", req.client_id)
                return False
            if req.link not in self._link_set():
                self._note(f"drag on unknown link {req.link!r}: ignored", req.client_id)
                return False
            f = drag_force(req.grab_world, req.pointer_world, self._settings)
            old = self._drags.get(req.client_id)
            if old is not None and old in self._pushes and b.update_push(old, f):
                pv = self._pushes[old]
                if pv.link == req.link:
                    self._pushes[old] = dataclasses.replace(pv, force_world=np.asarray(f, float))
                    self._last_event = f"drag on {req.link}: {np.linalg.norm(f):.0f} N"
                    return False
            old = self._drags.pop(req.client_id, None)
            if old is not None:
                self._remove_push(old)
            cmd = PushCommand(
                link=req.link,
                point_world=tuple(float(x) for x in req.grab_world),
                force_world=tuple(float(x) for x in f),
                duration_s=None,
                profile="step",
            )
            self._drags[req.client_id] = self._add_push(cmd, origin="drag", client_id=req.client_id)
            self._last_event = f"drag on {req.link}: {np.linalg.norm(f):.0f} N"
        elif isinstance(req, rq.DragEnd):
            pid = self._drags.pop(req.client_id, None)
            if pid is not None:
                self._remove_push(pid)
                self._last_event = "drag released"
        elif isinstance(req, rq.ClearPushes):
            b.clear_pushes()
            self._pushes.clear()
            self._drags.clear()
            self._detect_time.clear()
            self._last_event = "pushes cleared"
        elif isinstance(req, rq.SetPaused):
            self._paused = bool(req.paused)
        elif isinstance(req, rq.StepOnce):
            self._paused = True
            for _ in range(max(1, min(int(req.n), 1000))):
                self._step_once()
        elif isinstance(req, rq.Reset):
            b.reset()
            self._pushes.clear()
            self._drags.clear()
            self._detect_time.clear()
            self._error = ""
            self._last_event = "reset"
            return True
        elif isinstance(req, rq.SetSpeed):
            self._speed = clamp("speed", req.speed)
            return True
        elif isinstance(req, rq.SetPushSettings):
            if not isinstance(req.settings, PushSettings):
                self._note("push settings refused: not push settings", req.client_id)
                return False
            for msg in invalid_choices(req.settings):
                self._note(msg, req.client_id)
            self._settings = self._ranges.capped(req.settings)
        elif isinstance(req, rq.Rebuild):
            cfg = dataclasses.replace(
                self.config,
                robot=str(req.robot),
                mode=str(req.mode),
                sensors=str(req.sensors),
                observer_gain=clamp("observer_gain", req.observer_gain),
                threshold_scale=clamp("threshold_scale", req.threshold_scale),
                noise_scale=clamp("noise_scale", req.noise_scale),
                scenario=None,
            )
            try:
                cfg.checked(self._extra_robots)
            except AppConfigError as exc:
                self._note(f"not rebuilt: {exc}", req.client_id)
                return False
            try:
                self._build(cfg)
                self._error = ""
                self._note(f"rebuilt: {cfg.robot}, {cfg.mode}, {cfg.sensors}")
            except Exception as exc:
                self._note(f"rebuild failed ({exc}); kept the previous robot", req.client_id)
                log.exception("rebuild failed")
            return True
        elif isinstance(req, rq.Stop):
            self._stop.set()
        elif isinstance(req, rq.LoadScenario):
            self._load_scenario(req.path, req.client_id)
            return True
        return False

    def _load_scenario(self, path: str, client_id: int = -1) -> None:
        """Play a scenario file (the server resolves names to shipped files; no client path)."""
        try:
            self._build(dataclasses.replace(self.config, scenario=str(path)))
            self._error = ""
            self._note(f"scenario {os.path.basename(path)} loaded")
        except Exception as exc:
            self._note(f"scenario {os.path.basename(path)} failed: {exc}", client_id)
            log.exception("scenario failed")

    def _scenario_progress(self, scores_by_source: dict[str, ContactScore]):
        """Scenario playback state; keeps each event's score near its peak force."""
        b = self._backend
        sc = b.scenario
        if sc is None:
            return None
        best = self._event_best
        for name, score in scores_by_source.items():
            peak = max(best[name][0], score.force_true_n) if name in best else score.force_true_n
            if score.force_true_n >= SUMMARY_PEAK_FRACTION * peak:
                best[name] = (peak, score)
            else:
                best[name] = (peak, best[name][1])
        return ScenarioProgress(
            name=sc.name,
            duration=float(sc.duration),
            done=b.time >= sc.duration - 1e-9,
            events=tuple((name, sv[1]) for name, sv in best.items()),
        )

    def _publish(self) -> None:
        b = self._backend
        now = time.perf_counter()
        steps = self.stats["steps"]
        if self._rtf_window and b.dt != self._rtf_window[-1][2]:
            self._rtf_window.clear()  # rebuilt with another step
        self._rtf_window.append((now, steps, b.dt))
        if len(self._rtf_window) >= 2:
            (w0, k0, _), (w1, k1, _) = self._rtf_window[0], self._rtf_window[-1]
            rtf = (k1 - k0) * b.dt / (w1 - w0) if w1 > w0 else 0.0
        else:
            rtf = 0.0
        poses = self._poses()
        sensors_world = {}
        for s in b.sensors():
            pose = poses.get(s.link)
            if pose is not None:
                sensors_world[s.name] = pose @ s.link_from_sensor
        truth = b.true_contacts()
        est = b.estimate
        scores = []
        by_source: dict[str, ContactScore] = {}
        true_pushes = [c for c in truth if c.kind in ("push", "impactor")]
        if true_pushes:
            for c in true_pushes:
                pid = self._source_pid.get(c.source)
                if pid is None and c.source.startswith("push") and c.source[4:].isdigit():
                    pid = int(c.source[4:])
                score = score_push(
                    b.robot,
                    c.link,
                    c.point_world,
                    c.force_world,
                    est,
                    self._detect_time.get(pid),
                )
                scores.append(score)
                by_source[c.source] = score
        else:
            for pid, pv in self._pushes.items():
                scores.append(
                    score_push(
                        b.robot,
                        pv.link,
                        pv.point_world,
                        pv.force_world,
                        est,
                        self._detect_time.get(pid),
                    )
                )
        self._seq += 1
        frame = Frame(
            seq=self._seq,
            generation=self._generation,
            t=b.time,
            rtf=rtf,
            speed=self._speed,
            paused=self._paused,
            fallen=bool(b.fallen),
            note=self._error or b.status_note(),
            robot_name=str(b.robot.name),
            link_poses_world=poses,
            true_contacts=truth,
            pushes=list(self._pushes.values()),
            estimate=est,
            sensors_world=sensors_world,
            scores=scores,
            step_cost_us=float(np.mean(self._cost_window)) if self._cost_window else 0.0,
            last_event=self._last_event,
            config=self.config,
            robot_info=self._robot_info if self._info_pending else None,
            env=b.environment(),
            push_count=self.stats.get("pushes", 0),
            steps=steps,
            wall=now,
            notes=tuple(self._notes),
            settings=self._settings,
            last_ended=self._last_ended,
            scenario=self._scenario_progress(by_source),
        )
        self._info_pending = False
        if self._sink is not None:
            self._sink(frame)
        with self._cond:
            self._frame = frame
            self.stats["frames"] += 1
            self._cond.notify_all()


def _finite3(*vectors) -> bool:
    """Every vector is 3 finite numbers (client values are checked before any use)."""
    try:
        arrs = [np.asarray(v, dtype=float).reshape(-1) for v in vectors]
    except (TypeError, ValueError):
        return False
    return all(a.shape == (3,) and bool(np.all(np.isfinite(a))) for a in arrs)


def run_offline(config: BackendConfig, duration_s: float, fps: float, on_frame) -> SimLoop:
    """Step simulation + estimator as fast as possible (no threads), calling on_frame(frame)
    every 1/fps simulated seconds. Used to render exported demos."""
    loop = SimLoop(config, realtime=False)
    loop._build(loop.config)
    loop._publish()
    on_frame(loop._frame)
    period = 1.0 / fps
    next_t = loop._backend.time + period
    end = loop._backend.time + duration_s
    while loop._backend.time < end - 1e-9:
        loop._step_once()
        if loop._backend.time >= next_t - 1e-9:
            next_t += period
            loop._publish()
            on_frame(loop._frame)
    return loop


class _PipeSender:
    """Sends frames and messages to the parent process from its own thread.

    The simulation loop pickles (so the frame is captured as it is now) and hands the bytes
    over; it never waits for the pipe (a full pipe blocks until the parent's reader catches
    up, and that reader shares its interpreter lock with the drawing thread). Only the newest
    frame waits to be sent: a frame still waiting when a newer one comes is dropped (frames
    are snapshots), and its ``robot_info`` goes with the newer one. Messages (tuples) are
    never dropped and keep their order.
    """

    def __init__(self, conn, on_broken: Callable[[], None]) -> None:
        from multiprocessing.reduction import ForkingPickler

        self._dumps = ForkingPickler.dumps  # what Connection.send uses; recv() reads it back
        self._conn = conn
        self._on_broken = on_broken
        self._items: collections.deque = collections.deque()  # (kind, robot_info, bytes)
        self._cond = threading.Condition()
        self.dropped = 0
        self._thread = threading.Thread(target=self._run, name="frame-sender", daemon=True)
        self._thread.start()

    def put(self, obj) -> None:
        is_frame = isinstance(obj, Frame)
        data = bytes(self._dumps(obj))
        with self._cond:
            items = self._items
            if is_frame and items and items[-1][0] == "frame":
                _, info, _ = items.pop()
                self.dropped += 1
                if obj.robot_info is None and info is not None:  # rare: just after a rebuild
                    obj = dataclasses.replace(obj, robot_info=info)
                    data = bytes(self._dumps(obj))
            items.append(("frame", obj.robot_info, data) if is_frame else ("message", None, data))
            self._cond.notify()

    def close(self, timeout: float = 5.0) -> None:
        """Send what is queued, then stop the thread."""
        with self._cond:
            self._items.append(("end", None, None))
            self._cond.notify()
        self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._items)
                _, _, data = self._items.popleft()
            if data is None:
                return
            try:
                self._conn.send_bytes(data)
            except (BrokenPipeError, EOFError, OSError):
                self._on_broken()
                return


def _child_main(config, publish_hz, req_q, conn, extra_robots=()) -> None:
    """Entry point of the simulation process."""
    import faulthandler

    faulthandler.enable()
    loop = SimLoop(config, publish_hz=publish_hz, extra_robots=extra_robots)
    sender = _PipeSender(conn, on_broken=loop._stop.set)
    loop._sink = sender.put
    loop.requests = req_q
    loop._run()
    loop.stats["frames_dropped"] = sender.dropped
    sender.put(("stopped", loop.stats))
    sender.close()
    try:
        conn.close()
    except OSError:
        pass


class SimProcess(_FrameSource):
    """Same interface as SimLoop, but the simulation runs in its own process (own core, own GIL).

    On a 2-core machine this keeps the 1 kHz simulation + estimator loop from competing with the
    drawing thread and viser's event loop for one interpreter lock. Requests are pickled to the
    child through a queue; frames come back through a pipe at publish_hz.
    """

    def __init__(
        self,
        config: BackendConfig | None = None,
        *,
        publish_hz: float = 50.0,
        extra_robots: tuple[str, ...] = (),
    ):
        import multiprocessing as mp

        self.config = config or BackendConfig()
        self._extra_robots = tuple(extra_robots)
        self.publish_hz = publish_hz
        self._ctx = mp.get_context("spawn")
        self.requests = self._ctx.Queue()
        self._frame: Frame | None = None
        self._robot: RobotInfo | None = None
        self._cond = threading.Condition()
        self._error = ""
        self._proc = None
        self._reader: threading.Thread | None = None
        self.stats = {"frames": 0}
        self.child_stats: dict = {}

    def start(self, timeout: float = 180.0) -> None:
        parent, child = self._ctx.Pipe(duplex=False)
        self._conn = parent
        self._proc = self._ctx.Process(
            target=_child_main,
            args=(self.config, self.publish_hz, self.requests, child, self._extra_robots),
            name="proprioscope-sim",
            daemon=True,
        )
        self._proc.start()
        child.close()
        self._reader = threading.Thread(target=self._read, name="sim-reader", daemon=True)
        self._reader.start()
        with self._cond:
            self._cond.wait_for(lambda: self._frame is not None or self._error, timeout)
        if self._frame is None:
            self.stop()
            raise RuntimeError("simulation process failed to start:\n" + self._error)

    def _read(self) -> None:
        while True:
            try:
                obj = self._conn.recv()
            except (EOFError, OSError):
                with self._cond:
                    if not self._error:
                        self._error = "simulation process ended"
                    self._cond.notify_all()
                return
            if isinstance(obj, tuple):
                if obj[0] == "error":
                    self._error = obj[1]
                elif obj[0] == "stopped":
                    self.child_stats = obj[1]
                with self._cond:
                    self._cond.notify_all()
                continue
            with self._cond:
                if obj.robot_info is not None:
                    self._robot = obj.robot_info
                self._frame = obj
                self.stats["frames"] += 1
                self._cond.notify_all()

    @property
    def robot(self) -> RobotInfo | None:
        return self._robot

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def stop(self) -> None:
        if self._proc is None:
            return
        try:
            self.requests.put(rq.Stop())
        except (OSError, ValueError):
            pass
        self._proc.join(timeout=10)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5)
        self._proc = None


__all__ = ["Frame", "PushView", "RobotInfo", "SensorView", "SimLoop", "SimProcess", "run_offline"]
