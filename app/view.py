"""The 3D scene: robot meshes, true and estimated contacts, F/T wrenches, legend.

Only the drawing thread calls `SceneView.draw`; every update of one frame is batched in
`server.atomic()`. The view is also used headless (scene serializer) for exported demos.

Truth and estimate differ in shape, not only in colour, so both show when they coincide: a
true force is a wide translucent sleeve (an arrow pressing on the point, a ball at the point);
an estimated force is a thin solid arrow with a solid dot, seen inside the sleeve. A best guess
(ambiguous data, ``ContactEstimate.guess``) is never drawn like that: it is a translucent blue
ball of radius ``spread`` around the guessed point, with a faded translucent arrow and no dot,
so an uncertain location cannot be mistaken for an isolated one. Colours come
from the Okabe-Ito colour-blind-safe palette and appear in no robot mesh: reddish purple for
the truth, blue for the estimate, bluish green for F/T wrenches, yellow for "detected, not
isolable".
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import trimesh
import viser

from app.assets import LinkMesh
from app.backend import TrueContactView
from app.status import collisions, contact_label, status_line
from estimator.types import Estimate

TRUE_COLOR = (204, 121, 167)  # Okabe-Ito reddish purple: true contacts
EST_COLOR = (0, 114, 178)  # Okabe-Ito blue: estimated contact points and forces
UNSURE_COLOR = (240, 228, 66)  # Okabe-Ito yellow: detected but not isolable (link tint)
FT_COLOR = (0, 158, 115)  # Okabe-Ito bluish green: external wrench seen by each F/T sensor
DETECTED_TINT = (86, 180, 233)  # Okabe-Ito sky blue: link with an isolated collision
COLLISION_COLOR = (150, 150, 150)
SKY_LIGHT = (255, 255, 255)  # hemisphere light from above and from the floor (RGB)
GROUND_LIGHT = (170, 170, 180)
TRUE_OPACITY = 0.45  # the sleeve of a true force, translucent so the estimate shows inside
TRACE_S = 3.0  # the last push fades out over this much simulated time [s]
TRACE_OPACITY = 0.35
STATUS_AT = (0.0, 0.75, 1.4)  # world position of the status label [m]
MAX_ARROW_M = 0.6  # longest drawn force arrow by default [m] (scaled to the robot's height)
LEGEND_HEX = {
    "truth": "#cc79a7",
    "estimate": "#0072b2",
    "ft": "#009e73",
    "unsure": "#c8b400",
    "detected": "#56b4e9",
}
# pose change below which a node is not re-sent [m, rotation matrix entries]: 0.1 mm, 0.006 deg
# (a swaying robot otherwise re-sends every link every frame, ~2 viser messages per link)
POSE_EPS = 1e-4
GUESS_OPACITY = 0.25  # the ball of a best guess: the region of points consistent with the data
GUESS_ARROW_OPACITY = 0.4  # its faded force arrow (a guess has no solid arrow)
GUESS_MIN_M = 0.03  # smallest drawn radius of a best guess's ball [m], visible at any zoom
GUESS_MAX_FRACTION = 0.4  # largest drawn radius, as a fraction of the longest arrow (unknown: this)
MESH_EPS_M = 2e-3  # a translucent arrow mesh is re-sent when an arrow end moved this much [m]


@dataclasses.dataclass(kw_only=True)
class Layers:
    """Which layers are visible, and the force scale [m per N]."""

    robot: bool = True
    collision: bool = False
    truth: bool = True
    estimate: bool = True
    ft: bool = True
    # end-effector loads (a foot's ground reaction, true and estimated): off by default, they
    # are not collisions, and drawn up from the sole they run inside the leg (only a sliver
    # between the shins shows, a blue-and-purple patch one could read as a contact)
    support: bool = False
    labels: bool = False
    force_scale_m_per_n: float = 0.003
    support_scale_m_per_n: float = 0.001
    max_arrow_m: float = MAX_ARROW_M

    def fit_robot(self, height_m: float, click_default_n: float, weight_n: float) -> None:
        """Arrow scales for a robot: the default click force is drawn 0.35 of its height
        long (seen at >= 0.2 of its height from the clicking camera, see
        ``app.interaction.push_direction``), half its weight (one foot's load) 0.25 of its
        height; no arrow longer than half its height."""
        self.force_scale_m_per_n = 0.35 * height_m / max(click_default_n, 1e-9)
        self.support_scale_m_per_n = 0.5 * height_m / max(weight_n, 1e-9)
        self.max_arrow_m = 0.5 * height_m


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


def arrow_segments(
    points, forces, scale: float, *, head_at_point: bool, max_m: float = MAX_ARROW_M
) -> np.ndarray:
    """(N, 2, 3) arrow start/end points for forces [N] at points [m].

    Length = scale * |f|, capped at max_m. With head_at_point the arrow ends at the point
    (a force pressing on the body there), unless its tail would lie below the floor (z < 0, e.g.
    ground reactions on the soles): then it starts at the point.
    """
    p = np.asarray(points, float).reshape(-1, 3)
    f = np.asarray(forces, float).reshape(-1, 3) * scale
    n = np.linalg.norm(f, axis=1, keepdims=True)
    f = np.where(n > max_m, f * (max_m / np.maximum(n, 1e-12)), f)
    if not head_at_point:
        return np.stack([p, p + f], axis=1)
    tail = p - f
    below = tail[:, 2] < 0.0
    start = np.where(below[:, None], p, tail)
    end = np.where(below[:, None], p + f, p)
    return np.stack([start, end], axis=1)


def _ring(center: np.ndarray, u: np.ndarray, v: np.ndarray, r: float, n: int) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return center + r * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)


def arrow_mesh(
    segments: np.ndarray,
    shaft_radius: float,
    head_radius: float,
    head_length: float,
    ball_radius: float = 0.0,
    sections: int = 14,
) -> tuple[np.ndarray, np.ndarray]:
    """One triangle mesh (V, 3) float32, (F, 3) uint32 of arrows (tail, tip) [m], each with a
    ball of ``ball_radius`` at its tip (0: none). Empty input gives an empty mesh."""
    verts: list[np.ndarray] = []
    faces: list[np.ndarray] = []
    n = sections
    k = np.arange(n)
    side = np.stack([k, (k + 1) % n, n + (k + 1) % n], 1), np.stack([k, n + (k + 1) % n, n + k], 1)
    ball = trimesh.creation.icosphere(subdivisions=1, radius=1.0) if ball_radius > 0 else None
    for tail, tip in np.asarray(segments, float).reshape(-1, 2, 3):
        axis = tip - tail
        length = float(np.linalg.norm(axis))
        if length < 1e-6:
            continue
        w = axis / length
        u = np.cross(w, (1.0, 0.0, 0.0) if abs(w[0]) < 0.9 else (0.0, 1.0, 0.0))
        u /= np.linalg.norm(u)
        v = np.cross(w, u)
        hl = min(head_length, 0.5 * length)
        neck = tip - hl * w
        base = len(np.concatenate(verts)) if verts else 0
        rings = np.vstack(
            [
                _ring(tail, u, v, shaft_radius, n),
                _ring(neck, u, v, shaft_radius, n),
                _ring(neck, u, v, head_radius, n),
                tip[None, :],
                tail[None, :],
            ]
        )
        f = [side[0], side[1]]  # shaft
        f.append(np.stack([2 * n + k, 2 * n + (k + 1) % n, np.full(n, 3 * n)], 1))  # cone
        f.append(np.stack([2 * n + (k + 1) % n, 2 * n + k, n + k], 1))  # head's back face
        f.append(np.stack([n + k, n + (k + 1) % n, 2 * n + (k + 1) % n], 1))
        f.append(np.stack([(k + 1) % n, k, np.full(n, 3 * n + 1)], 1))  # tail cap
        verts.append(rings)
        faces.append(np.vstack(f) + base)
        if ball is not None:
            base = len(np.concatenate(verts))
            verts.append(np.asarray(ball.vertices) * ball_radius + tip)
            faces.append(np.asarray(ball.faces) + base)
    if not verts:
        return np.zeros((3, 3), np.float32), np.array([[0, 1, 2]], np.uint32)
    return (
        np.ascontiguousarray(np.vstack(verts), dtype=np.float32),
        np.ascontiguousarray(np.vstack(faces), dtype=np.uint32),
    )


def guess_radius_m(spread_m: float, max_arrow_m: float) -> float:
    """Drawn radius [m] of a best guess's ball: its spread clamped to
    [GUESS_MIN_M, GUESS_MAX_FRACTION * max_arrow_m]; the largest when the spread is unknown."""
    top = max(GUESS_MIN_M, GUESS_MAX_FRACTION * max_arrow_m)
    if not math.isfinite(spread_m):
        return top
    return float(min(max(spread_m, GUESS_MIN_M), top))


def sphere_mesh(centers: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One triangle mesh (V, 3) float32, (F, 3) uint32 of balls [m] (a placeholder triangle,
    drawn hidden, when there are none)."""
    centers = np.asarray(centers, float).reshape(-1, 3)
    if len(centers) == 0:
        return np.zeros((3, 3), np.float32), np.array([[0, 1, 2]], np.uint32)
    unit = trimesh.creation.icosphere(subdivisions=2)
    nv = len(unit.vertices)
    verts = [c + r * unit.vertices for c, r in zip(centers, np.asarray(radii, float), strict=True)]
    faces = [unit.faces + i * nv for i in range(len(centers))]
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32)


@dataclasses.dataclass
class EstimateMarks:
    """What the estimate layer draws [m]: solid arrows and dots for isolated contacts,
    translucent balls and faded arrows for best guesses; the end-effector loads (drawn on the
    support layer) as solid arrows."""

    solid_arrows: np.ndarray  # (N, 2, 3) tail, tip
    solid_points: np.ndarray  # (N, 3)
    support_arrows: np.ndarray  # (E, 2, 3) end-effector loads at the support scale
    guess_centers: np.ndarray  # (G, 3)
    guess_radii: np.ndarray  # (G,)
    guess_arrows: np.ndarray  # (G, 2, 3)


def estimate_marks(est: Estimate | None, layers: Layers) -> EstimateMarks:
    """The estimate's drawing: isolated pushes at the push scale, end-effector loads at the
    support scale, best guesses (finite point, not isolated) as balls of their clamped spread.
    Contacts neither isolated nor guessed are not drawn here (their link is tinted)."""
    s, cap = layers.force_scale_m_per_n, layers.max_arrow_m
    contacts = est.contacts if est is not None and est.valid else []
    iso = [c for c in contacts if c.isolated and c.kind != "end_effector"]
    ee = [c for c in contacts if c.isolated and c.kind == "end_effector"]
    guesses = [
        c
        for c in contacts
        if c.guess and not c.isolated and np.all(np.isfinite(np.asarray(c.point_world)))
    ]

    def arrows(cs, scale):
        return arrow_segments(
            [c.point_world for c in cs],
            [c.wrench_world[:3] for c in cs],
            scale,
            head_at_point=True,
            max_m=cap,
        )

    return EstimateMarks(
        solid_arrows=arrows(iso, s),
        solid_points=np.array([c.point_world for c in iso], float).reshape(-1, 3),
        support_arrows=arrows(ee, layers.support_scale_m_per_n),
        guess_centers=np.array([c.point_world for c in guesses], float).reshape(-1, 3),
        guess_radii=np.array([guess_radius_m(c.spread, cap) for c in guesses], float),
        guess_arrows=arrows(guesses, s),
    )


def merge_floor_contacts(contacts: list[TrueContactView]) -> list[TrueContactView]:
    """One true contact per link and kind for environment contacts: the summed force at the
    force-weighted mean point (a foot's 4 corner contacts read as one ground reaction)."""
    groups: dict[tuple[str, str], list[TrueContactView]] = {}
    for c in contacts:
        groups.setdefault((c.link, c.kind), []).append(c)
    out = []
    for (link, kind), cs in groups.items():
        f = np.sum([c.force_world for c in cs], axis=0)
        w = np.array([np.linalg.norm(c.force_world) for c in cs])
        pts = np.array([c.point_world for c in cs])
        p = (w[:, None] * pts).sum(0) / w.sum() if w.sum() > 1e-9 else pts.mean(0)
        out.append(
            TrueContactView(link=link, point_world=p, force_world=f, kind=kind, source=cs[0].source)
        )
    return out


class SceneView:
    """Owns the scene nodes of one viser server."""

    def __init__(self, server: viser.ViserServer):
        self.server = server
        self.scene = server.scene
        self.link_handles: dict[str, viser.MeshHandle] = {}
        self.collision_handles: dict[str, viser.MeshHandle] = {}
        self._collision_meshes: dict[str, LinkMesh] = {}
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
        # No shadows: the default key light's three shadow cascades draw the whole robot three
        # more times per frame (TALOS: 4 x 160k triangles), which a software-rendering
        # browser cannot keep up with (scripts/two_tabs.py)
        self.scene.configure_default_lights(cast_shadow=False)
        # No image-based lighting: viser's default environment map (an HDR image, filtered into
        # a cube map when a page loads) costs a software-rendering browser ~10x per frame (one
        # page: 0.25 -> 2.4 frames/s, scripts/two_tabs.py); a hemisphere light, sky to floor,
        # gives the shading it gave (every side of a link lit, the top brighter)
        self.scene.configure_environment_map(None)
        self.scene.add_light_hemisphere(
            "/light/hemisphere", sky_color=SKY_LIGHT, ground_color=GROUND_LIGHT, intensity=1.0
        )

    def base_color(self, body: str) -> tuple[int, int, int] | None:
        """The colour ``body``'s mesh shows when no detection tints it (None: no such mesh)."""
        return self._base_colors.get(body)

    def set_base_colors(self, colours) -> None:
        """Set the untinted colour of bodies (``{body: (r, g, b)}``, 0..255; unknown bodies are
        ignored); the drawing thread shows them on its next frame."""
        for body, colour in colours.items():
            if body in self._base_colors:
                self._base_colors[body] = colour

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
                flat_shading=True,  # welded vertices (assets.weld_vertices): faceted as drawn
                cast_shadow=False,
                receive_shadow=False,
                visible=self.layers.robot,
            )
            if on_click is not None:
                h.on_click(on_click)
            if on_drag is not None:
                h.on_drag("left", modifier="cmd/ctrl")(on_drag)
            self.link_handles[link] = h
            self._base_colors[link] = m.color
        # the collision layer's meshes are sent when it is first shown: off by default, they
        # would be a third of what every new page must receive and build before it shows
        self._collision_meshes = dict(collision)
        if self.layers.collision:
            self._add_collision_meshes()

    def _add_collision_meshes(self) -> None:
        for link, m in self._collision_meshes.items():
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

    def _label(
        self, key: str, text: str, position, visible: bool = True, always: bool = False
    ) -> None:
        h = self._labels.get(key)
        visible = visible and (always or self.layers.labels) and bool(text)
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
        if (
            last is not None
            and last.shape == arr.shape
            and (arr.size == 0 or np.max(np.abs(last - arr)) < eps)
        ):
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

    def _overlay_mesh(self, key: str, segments: np.ndarray, color, opacity: float, **shape):
        """A translucent arrow mesh (re-sent only when its arrows moved)."""
        seg = np.asarray(segments, np.float32).reshape(-1, 6)
        return self._overlay_shapes(key, seg, lambda: arrow_mesh(segments, **shape), color, opacity)

    def _overlay_shapes(self, key: str, seg: np.ndarray, build, color, opacity: float):
        """A translucent mesh of shapes described by the rows of seg [m], built by build();
        re-sent only when a row moved by MESH_EPS_M."""
        h = self._overlays.get(key)
        layer = getattr(self.layers, key.split("/")[0])
        visible = len(seg) > 0 and layer
        if h is not None and self._changed(key, seg, eps=MESH_EPS_M):
            v, f = build()
            if len(v) == len(h.vertices) and len(f) == len(h.faces):
                h.vertices = v  # same arrows, moved: the faces stay
            else:
                h.remove()
                h = None
        if h is None:
            v, f = build()
            self._sent_arrays[key] = seg.copy()
            h = self.scene.add_mesh_simple(
                f"/overlay/{key}",
                v,
                f,
                color=color,
                opacity=opacity,
                side="double",
                cast_shadow=False,
                receive_shadow=False,
                visible=visible,
            )
            self._overlays[key] = h
        if h.visible != visible:
            h.visible = visible
        return h

    def draw(self, frame) -> None:
        """Update every node from a simulation Frame (call from one thread only)."""
        lay = self.layers
        s = lay.force_scale_m_per_n
        cap = lay.max_arrow_m
        est = frame.estimate
        lb = self.link_body
        hits = collisions(est)
        unsure = {lb.get(c.link, c.link) for c in hits if not c.isolated}
        detected = {lb.get(c.link, c.link) for c in hits if c.isolated}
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
            if lay.collision and not self.collision_handles:
                self._add_collision_meshes()
            for link, h in self.collision_handles.items():
                pose = frame.link_poses_world.get(link)
                if pose is not None and lay.collision:
                    self._set_pose("c:" + link, h, pose)
                if h.visible != lay.collision:
                    h.visible = lay.collision

            self._draw_env(frame.env)

            # Truth: pushes press on their point (arrow head at the point, ball there);
            # environment contacts (one per foot, the support layer) push up from the sole.
            tc = frame.true_contacts
            push_like = [c for c in tc if c.kind in ("push", "impactor")]
            env = merge_floor_contacts([c for c in tc if c.kind not in ("push", "impactor")])
            seg_push = arrow_segments(
                [c.point_world for c in push_like],
                [c.force_world for c in push_like],
                s,
                head_at_point=True,
                max_m=cap,
            )
            seg_env = arrow_segments(
                [c.point_world for c in env],
                [c.force_world for c in env],
                lay.support_scale_m_per_n,
                head_at_point=False,
                max_m=cap,
            )
            r = 0.012 * cap / MAX_ARROW_M
            self._overlay_mesh(
                "truth/pushes",
                seg_push,
                TRUE_COLOR,
                TRUE_OPACITY,
                shaft_radius=2.2 * r,
                head_radius=4.5 * r,
                head_length=10 * r,
                ball_radius=3.0 * r,
            )
            self._overlay_mesh(
                "support/truth",
                seg_env,
                TRUE_COLOR,
                TRUE_OPACITY,
                shaft_radius=1.6 * r,
                head_radius=3.5 * r,
                head_length=8 * r,
            )
            self._draw_trace(frame, s, cap, r)

            # Estimates: isolated contacts get a solid dot and a thin solid arrow at the push
            # scale (end-effector loads: a thin solid arrow at the support scale, on the
            # support layer); best guesses get a
            # translucent ball of their spread and a faded arrow, no dot; other non-isolable
            # contacts only tint their link and carry a label (never drawn as if the point
            # were known).
            marks = estimate_marks(est, lay)
            self._overlay_arrows("estimate/arrows", marks.solid_arrows, EST_COLOR, 0.8 * r)
            self._overlay_arrows("support/estimate", marks.support_arrows, EST_COLOR, 0.8 * r)
            self._overlay_points("estimate/points", marks.solid_points, EST_COLOR, 2.5 * r)
            self._overlay_shapes(
                "estimate/guess_regions",
                np.c_[marks.guess_centers, marks.guess_radii].astype(np.float32),
                lambda: sphere_mesh(marks.guess_centers, marks.guess_radii),
                EST_COLOR,
                GUESS_OPACITY,
            )
            self._overlay_mesh(
                "estimate/guess_arrows",
                marks.guess_arrows,
                EST_COLOR,
                GUESS_ARROW_OPACITY,
                shaft_radius=0.8 * r,
                head_radius=2.5 * r,
                head_length=6 * r,
            )

            # F/T sensors: external force seen by each sensor, drawn at the sensor origin.
            ft_pts, ft_f = [], []
            for name, w in segment_wrenches(est, list(frame.sensors_world)):
                pose = frame.sensors_world.get(name)
                if pose is not None:
                    ft_pts.append(pose[:3, 3])
                    ft_f.append(np.asarray(w)[:3])
            seg_f = arrow_segments(
                ft_pts, ft_f, lay.support_scale_m_per_n, head_at_point=False, max_m=cap
            )
            self._overlay_arrows("ft/arrows", seg_f, FT_COLOR, 0.5 * r)

            # A drag shows its force where it pulls, whatever the label layer.
            drags = [p for p in frame.pushes if p.origin == "drag"]
            if drags:
                d = drags[0]
                cap_n = frame.settings.drag_max_n
                text = f"drag: {np.linalg.norm(d.force_world):.0f} N (cap {cap_n:.0f} N)"
                self._label("drag", text, d.point_world, always=True)
            else:
                self._label("drag", "", (0.0, 0.0, 0.0), visible=False, always=True)

            # Labels (recorded into exported demos, unlike the GUI panel).
            base = frame.link_poses_world.get(next(iter(frame.link_poses_world)))
            anchor = base[:3, 3] if base is not None else np.zeros(3)
            self._label("status", status_text(frame), STATUS_AT)
            for i, c in enumerate(hits[:4]):
                pose = frame.link_poses_world.get(c.link)
                pos = np.asarray(c.point_world) if c.isolated or c.guess else None
                if pos is not None and not np.all(np.isfinite(pos)):
                    pos = None
                if pos is None and pose is not None:
                    pos = pose[:3, 3]
                self._label(f"contact{i}", contact_label(c), pos if pos is not None else anchor)
            for i in range(len(hits[:4]), 4):
                self._label(f"contact{i}", "", anchor, visible=False)

    def _draw_trace(self, frame, scale: float, cap: float, r: float) -> None:
        """The last push that ended, fading out over TRACE_S of simulated time."""
        ended = frame.last_ended
        age = math.inf if ended is None else frame.t - ended.t_end
        alpha = TRACE_OPACITY * (1.0 - age / TRACE_S) if 0.0 <= age < TRACE_S else 0.0
        alpha = round(alpha / 0.05) * 0.05  # steps of 0.05: few opacity updates
        seg = (
            arrow_segments(
                [ended.push.point_world],
                [ended.push.force_world],
                scale,
                head_at_point=True,
                max_m=cap,
            )
            if ended is not None and alpha > 0.0
            else np.zeros((0, 2, 3))
        )
        h = self._overlay_mesh(
            "truth/trace",
            seg,
            TRUE_COLOR,
            max(alpha, 0.05),
            shaft_radius=2.2 * r,
            head_radius=4.5 * r,
            head_length=10 * r,
        )
        if alpha > 0.0 and h.opacity != alpha:
            h.opacity = alpha


def segment_wrenches(est: Estimate | None, sensor_names: list[str]) -> list[tuple[str, np.ndarray]]:
    """(sensor name, (6,) external wrench on its segment, world axes) from an Estimate, in
    ``RobotModel.sensors`` order."""
    w = est.segment_wrench_world if est is not None and est.valid else None
    if w is None:
        return []
    return list(zip(sensor_names, np.asarray(w, float).reshape(-1, 6), strict=False))


def status_text(frame) -> str:
    """Status for the 3D label (exported demos have no GUI panel): the panel's verdict
    (``app.status.status_line``), then the metrics of each push."""
    lines = [status_line(frame.estimate)]
    for sc in frame.scores[:3]:
        link = "right link" if sc.link_ok else "wrong/no link"
        pos = "" if sc.position_error_mm is None else f", point error {sc.position_error_mm:.0f} mm"
        fe = "" if sc.force_error_pct is None else f", force error {sc.force_error_pct:.0f} %"
        dd = (
            ""
            if sc.detection_delay_ms is None
            else f", detected after {sc.detection_delay_ms:.0f} ms"
        )
        lines.append(f"push on {sc.link_true}: {link}{pos}{fe}{dd}")
    return "\n".join(lines)


__all__ = [
    "EstimateMarks",
    "Layers",
    "SceneView",
    "arrow_mesh",
    "arrow_segments",
    "estimate_marks",
    "guess_radius_m",
    "sphere_mesh",
    "status_text",
]
