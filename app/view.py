"""The 3D scene: robot meshes, true and estimated contacts, F/T wrenches, legend.

Only the drawing thread calls `SceneView.draw`; every update of one frame is batched in
`server.atomic()`. The view is also used headless (scene serializer) for exported demos.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import viser

from app.assets import LinkMesh

TRUE_COLOR = (255, 120, 0)  # true contacts: pushes and environment contacts
EST_COLOR = (20, 110, 255)  # estimated contact points and forces
UNSURE_COLOR = (235, 190, 0)  # detected but not isolable: link tint only, no point
FT_COLOR = (170, 50, 210)  # external wrench seen by each F/T sensor
ROBOT_COLOR_SCALE = 1.0
DETECTED_TINT = (110, 165, 255)
COLLISION_COLOR = (60, 200, 90)
STATUS_AT = (0.0, 0.75, 1.4)  # world position of the status label [m]
MAX_ARROW_M = 0.6  # longest drawn force arrow [m]
# pose change below which a node is not re-sent [m, rotation matrix entries]: 0.1 mm, 0.006 deg
# (a swaying robot otherwise re-sends every link every frame, ~2 viser messages per link)
POSE_EPS = 1e-4


@dataclasses.dataclass(kw_only=True)
class Layers:
    """Which layers are visible, and the force scale [m per N]."""

    robot: bool = True
    collision: bool = False
    truth: bool = True
    estimate: bool = True
    ft: bool = True
    labels: bool = False
    force_scale_m_per_n: float = 0.003


def wxyz_of(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (largest-component branch).

    Not pinocchio's Quaternion: building one per link per frame leaked ~80 bytes per call
    (pin 4.1.0 / eigenpy), i.e. the server's memory grew by ~0.15 MB/s while drawing.
    """
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = np.asarray(R, float)[:3, :3].tolist()
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = (0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = ((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return np.array(q) / n


def arrow_segments(points, forces, scale: float, *, head_at_point: bool) -> np.ndarray:
    """(N, 2, 3) arrow start/end points for forces [N] at points [m].

    Length = scale * |f|, capped at MAX_ARROW_M. With head_at_point the arrow ends at the point
    (a force pressing on the body there), unless its tail would lie below the floor (z < 0, e.g.
    ground reactions on the soles): then it starts at the point.
    """
    p = np.asarray(points, float).reshape(-1, 3)
    f = np.asarray(forces, float).reshape(-1, 3) * scale
    n = np.linalg.norm(f, axis=1, keepdims=True)
    f = np.where(n > MAX_ARROW_M, f * (MAX_ARROW_M / np.maximum(n, 1e-12)), f)
    if not head_at_point:
        return np.stack([p, p + f], axis=1)
    tail = p - f
    below = tail[:, 2] < 0.0
    start = np.where(below[:, None], p, tail)
    end = np.where(below[:, None], p + f, p)
    return np.stack([start, end], axis=1)


class SceneView:
    """Owns the scene nodes of one viser server."""

    def __init__(self, server: viser.ViserServer):
        self.server = server
        self.scene = server.scene
        self.link_handles: dict[str, viser.MeshHandle] = {}
        self.collision_handles: dict[str, viser.MeshHandle] = {}
        self._base_colors: dict[str, tuple[int, int, int]] = {}
        self._tints: dict[str, tuple[int, int, int]] = {}
        self._overlays: dict[str, object] = {}
        self._labels: dict[str, viser.LabelHandle] = {}
        self._env: dict[str, object] = {}
        self._nudge = 1e-4
        self.layers = Layers()
        self.link_body: dict[str, str] = {}
        self._sent: dict[str, np.ndarray] = {}
        self._sent_arrays: dict[str, np.ndarray] = {}
        self.scene.add_grid("/floor", width=6.0, height=6.0, cell_size=0.25, position=(0, 0, 0))
        self.scene.set_up_direction("+z")

    def build_robot(
        self,
        visual: dict[str, LinkMesh],
        collision: dict[str, LinkMesh],
        *,
        on_click: Callable | None = None,
        on_drag: Callable | None = None,
        link_body: dict[str, str] | None = None,
    ) -> None:
        """(Re)create the robot meshes (one per rigid body, named by its first link).

        Callbacks are attached to every visual mesh. link_body maps every URDF link to the body
        node that draws it (for tinting detected links).
        """
        self.link_body = dict(link_body or {})
        for h in list(self.link_handles.values()) + list(self.collision_handles.values()):
            h.remove()
        self.link_handles.clear()
        self.collision_handles.clear()
        self._base_colors.clear()
        self._tints.clear()
        self._sent.clear()
        for h in self._env.values():
            h.remove()
        self._env.clear()
        for link, m in visual.items():
            h = self.scene.add_mesh_simple(
                f"/robot/{link}",
                m.vertices_link,
                m.faces,
                color=m.color,
                side="double",
                visible=self.layers.robot,
            )
            if on_click is not None:
                h.on_click(on_click)
            if on_drag is not None:
                h.on_drag("left", modifier="cmd/ctrl")(on_drag)
            self.link_handles[link] = h
            self._base_colors[link] = m.color
        for link, m in collision.items():
            self.collision_handles[link] = self.scene.add_mesh_simple(
                f"/collision/{link}",
                m.vertices_link,
                m.faces,
                color=COLLISION_COLOR,
                opacity=0.45,
                flat_shading=True,
                visible=self.layers.collision,
            )

    def _overlay_arrows(self, key: str, segments: np.ndarray, color, radius: float) -> None:
        h = self._overlays.get(key)
        visible = len(segments) > 0 and getattr(self.layers, key.split("/")[0])
        pts = segments if len(segments) else np.zeros((1, 2, 3))
        pts = pts.astype(np.float32)
        if h is None:
            h = self.scene.add_arrows(
                f"/overlay/{key}",
                pts,
                colors=color,
                shaft_radius=radius,
                head_radius=2.5 * radius,
                head_length=6 * radius,
                visible=visible,
            )
            self._overlays[key] = h
        else:
            if visible and self._changed(key, pts):
                h.points = pts
            if h.visible != visible:
                h.visible = visible

    def _overlay_points(self, key: str, points: np.ndarray, color, size: float) -> None:
        h = self._overlays.get(key)
        visible = len(points) > 0 and getattr(self.layers, key.split("/")[0])
        pts = (points if len(points) else np.zeros((1, 3))).astype(np.float32)
        if h is None:
            h = self.scene.add_point_cloud(
                f"/overlay/{key}",
                pts,
                colors=color,
                point_size=size,
                point_shape="circle",
                precision="float32",
                visible=visible,
            )
            self._overlays[key] = h
        else:
            if visible and self._changed(key, pts):
                h.points = pts
            if h.visible != visible:
                h.visible = visible

    def _label(self, key: str, text: str, position, visible: bool = True) -> None:
        h = self._labels.get(key)
        visible = visible and self.layers.labels and bool(text)
        if h is None:
            self._labels[key] = self.scene.add_label(
                f"/labels/{key}",
                text or " ",
                position=tuple(float(x) for x in position),
                visible=visible,
                font_screen_scale=0.8,
            )
            return
        pos = np.asarray(position, float)
        if h.text != text and text:
            h.text = text
            # viser's client redraws a label's text when its pose changes; nudge it by 0.1 mm.
            self._nudge = -self._nudge
            pos = pos + np.array([0.0, 0.0, self._nudge])
        h.position = tuple(float(x) for x in pos)
        if h.visible != visible:
            h.visible = visible

    def _changed(self, key: str, arr: np.ndarray, eps: float = 5e-4) -> bool:
        """Whether an overlay array differs from what was last sent (shape or > eps [m])."""
        last = self._sent_arrays.get(key)
        if last is not None and last.shape == arr.shape and np.max(np.abs(last - arr)) < eps:
            return False
        self._sent_arrays[key] = arr.copy()
        return True

    def _set_pose(self, key: str, handle, pose: np.ndarray) -> None:
        """Send a node pose only when it moved (viser's own check is costly per call)."""
        last = self._sent.get(key)
        if last is not None and np.max(np.abs(last - pose)) < POSE_EPS:
            return
        self._sent[key] = pose.copy()
        handle.position = pose[:3, 3]
        handle.wxyz = wxyz_of(pose[:3, :3])

    def _draw_env(self, bodies) -> None:
        for b in bodies:
            h = self._env.get(b.name)
            if h is None:
                if b.kind == "table":
                    h = self.scene.add_box(
                        f"/env/{b.name}", color=(150, 115, 80), dimensions=tuple(b.size)
                    )
                else:
                    h = self.scene.add_icosphere(
                        f"/env/{b.name}", radius=float(b.size[0]), color=(90, 90, 90)
                    )
                self._env[b.name] = h
            self._set_pose("env:" + b.name, h, b.pose_world)

    def draw(self, frame) -> None:
        """Update every node from a simulation Frame (call from one thread only)."""
        lay = self.layers
        s = lay.force_scale_m_per_n
        est = frame.estimate
        lb = self.link_body
        detected = set(getattr(est, "detected_links", []) or []) if est is not None else set()
        contacts = list(getattr(est, "contacts", []) or []) if est is not None else []
        unsure = {lb.get(c.link, c.link) for c in contacts if not getattr(c, "isolated", True)}
        detected = {lb.get(k, k) for k in detected}
        with self.server.atomic():
            for link, h in self.link_handles.items():
                pose = frame.link_poses_world.get(link)
                if pose is None:
                    continue
                self._set_pose(link, h, pose)
                tint = (
                    UNSURE_COLOR
                    if link in unsure
                    else DETECTED_TINT
                    if link in detected
                    else self._base_colors[link]
                )
                if self._tints.get(link) != tint:
                    h.color = tint
                    self._tints[link] = tint
                if h.visible != lay.robot:
                    h.visible = lay.robot
            for link, h in self.collision_handles.items():
                pose = frame.link_poses_world.get(link)
                if pose is not None and lay.collision:
                    self._set_pose("c:" + link, h, pose)
                if h.visible != lay.collision:
                    h.visible = lay.collision

            self._draw_env(frame.env)

            # Truth: pushes (arrow head at the point) and environment contacts (tail at point).
            tc = frame.true_contacts
            push_like = [c for c in tc if c.kind in ("push", "impactor")]
            env = [c for c in tc if c.kind not in ("push", "impactor")]
            if not tc and frame.pushes:  # backend without truth: show what the app applied
                push_like = frame.pushes
            seg_t = np.concatenate(
                [
                    arrow_segments(
                        [c.point_world for c in push_like],
                        [c.force_world for c in push_like],
                        s,
                        head_at_point=True,
                    ),
                    arrow_segments(
                        [c.point_world for c in env],
                        [c.force_world for c in env],
                        s,
                        head_at_point=False,
                    ),
                ]
            )
            pts_t = np.array([c.point_world for c in push_like + env]).reshape(-1, 3)
            self._overlay_arrows("truth/arrows", seg_t, TRUE_COLOR, 0.012)
            self._overlay_points("truth/points", pts_t, TRUE_COLOR, 0.04)

            # Estimates: isolated contacts get a point and a force arrow; non-isolable ones only
            # tint their link and carry a label (never drawn as if the point were known).
            iso = [c for c in contacts if getattr(c, "isolated", True)]
            seg_e = arrow_segments(
                [c.point_world for c in iso],
                [np.asarray(c.wrench_world)[:3] for c in iso],
                s,
                head_at_point=True,
            )
            pts_e = np.array([c.point_world for c in iso]).reshape(-1, 3)
            self._overlay_arrows("estimate/arrows", seg_e, EST_COLOR, 0.007)
            self._overlay_points("estimate/points", pts_e, EST_COLOR, 0.025)

            # F/T sensors: external force seen by each sensor, drawn at the sensor origin.
            ft_pts, ft_f = [], []
            for name, w in segment_wrenches(est, list(frame.sensors_world)):
                pose = frame.sensors_world.get(name)
                if pose is not None:
                    ft_pts.append(pose[:3, 3])
                    ft_f.append(np.asarray(w)[:3])
            seg_f = arrow_segments(ft_pts, ft_f, s, head_at_point=False)
            self._overlay_arrows("ft/arrows", seg_f, FT_COLOR, 0.006)

            # Labels (recorded into exported demos, unlike the GUI panel).
            base = frame.link_poses_world.get(next(iter(frame.link_poses_world)))
            anchor = base[:3, 3] if base is not None else np.zeros(3)
            self._label("status", status_text(frame), STATUS_AT)
            for i, c in enumerate(contacts[:4]):
                pose = frame.link_poses_world.get(c.link)
                pos = np.asarray(c.point_world) if getattr(c, "isolated", True) else None
                if pos is None and pose is not None:
                    pos = pose[:3, 3]
                self._label(f"contact{i}", contact_label(c), pos if pos is not None else anchor)
            for i in range(len(contacts), 4):
                self._label(f"contact{i}", "", anchor, visible=False)


def segment_wrenches(est, sensor_names: list[str]) -> list[tuple[str, np.ndarray]]:
    """(sensor name, (6,) external wrench on its segment, world axes) from an Estimate.

    The estimator gives an (S, 6) array in sensor order (older versions: a dict by name).
    """
    w = getattr(est, "segment_wrench_world", None) if est is not None else None
    if w is None:
        return []
    if isinstance(w, dict):
        return [(k, np.asarray(v, float)) for k, v in w.items()]
    arr = np.asarray(w, float).reshape(-1, 6)
    return list(zip(sensor_names, arr, strict=False))


def contact_label(c) -> str:
    method = {"jt": "joint torques", "ft": "F/T"}.get(getattr(c, "method", ""), "?")
    f = float(np.linalg.norm(np.asarray(c.wrench_world)[:3]))
    if not getattr(c, "isolated", True):
        return f"{c.link}: detected, not isolable ({method})"
    if getattr(c, "kind", "") == "end_effector":
        return f"contact {c.link}: {f:.0f} N ({method}, end effector)"
    return f"est. {c.link}: {f:.0f} N ({method})"


def status_text(frame) -> str:
    """Status for the 3D label (exported demos have no GUI panel)."""
    est = frame.estimate
    if est is None:
        det = "estimator: none"
    else:
        det = "collision detected" if getattr(est, "detected", False) else "no collision"
        det += f", rank deficit {getattr(est, 'rank_deficit', 0)}"
    lines = [det]
    for s in frame.scores[:3]:
        link = "right link" if s.link_ok else "wrong/no link"
        pos = "" if s.position_error_mm is None else f", point error {s.position_error_mm:.0f} mm"
        fe = "" if s.force_error_pct is None else f", force error {s.force_error_pct:.0f} %"
        dd = (
            ""
            if s.detection_delay_ms is None
            else f", detected after {s.detection_delay_ms:.0f} ms"
        )
        lines.append(f"push on {s.link_true}: {link}{pos}{fe}{dd}")
    return "\n".join(lines)
