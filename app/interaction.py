"""Pure decision logic of the UI: click -> push, drag -> force, input clamping.

Nothing here touches viser, MuJoCo or threads, so every rule is tested without a browser.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

DURATION_MODES = ("tap", "hold", "until cleared")
TAP_DURATION_S = 0.5

# Ranges of every numeric input (GUI and requests are clamped to these).
LIMITS: dict[str, tuple[float, float]] = {
    "magnitude_n": (0.0, 400.0),
    "hold_s": (0.1, 30.0),
    "drag_gain_n_per_m": (10.0, 2000.0),
    "drag_max_n": (1.0, 600.0),
    "observer_gain": (1.0, 900.0),  # K_O * dt must stay below 1 (dt = 1 ms)
    "threshold_scale": (0.1, 20.0),
    "noise_scale": (0.0, 10.0),
    "speed": (0.05, 1.0),
    "force_scale_m_per_n": (0.0005, 0.05),
}


def clamp(name: str, value: float) -> float:
    """Clamp a named input into its range; NaN and inf map to the range's lower bound."""
    lo, hi = LIMITS[name]
    try:
        x = float(value)
    except (TypeError, ValueError):
        return lo
    if not math.isfinite(x):
        return hi if x == math.inf else lo
    return min(max(x, lo), hi)


@dataclasses.dataclass(frozen=True, kw_only=True)
class PushSettings:
    """Panel settings that shape a click push.

    Attributes:
        magnitude_n: force magnitude of a click push [N].
        duration_mode: one of DURATION_MODES.
        hold_s: duration of a "hold" push [s].
        profile: time profile name understood by the simulation (e.g. "step").
        drag_gain_n_per_m: drag force per metre of drag length [N/m].
        drag_max_n: upper bound of a drag force [N].
    """

    magnitude_n: float = 50.0
    duration_mode: str = "tap"
    hold_s: float = 2.0
    profile: str = "step"
    drag_gain_n_per_m: float = 300.0
    drag_max_n: float = 300.0

    def clamped(self) -> PushSettings:
        mode = self.duration_mode if self.duration_mode in DURATION_MODES else "tap"
        return dataclasses.replace(
            self,
            magnitude_n=clamp("magnitude_n", self.magnitude_n),
            duration_mode=mode,
            hold_s=clamp("hold_s", self.hold_s),
            drag_gain_n_per_m=clamp("drag_gain_n_per_m", self.drag_gain_n_per_m),
            drag_max_n=clamp("drag_max_n", self.drag_max_n),
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class PushCommand:
    """A push the simulation thread should apply.

    Attributes:
        link: URDF link name.
        point_world: (3,) application point on the link surface, world frame [m].
        force_world: (3,) force, world frame [N].
        duration_s: how long it acts [s]; None = until cleared or released.
        profile: time profile name.
    """

    link: str
    point_world: tuple[float, float, float]
    force_world: tuple[float, float, float]
    duration_s: float | None
    profile: str


def duration_for(settings: PushSettings) -> float | None:
    """Push duration [s] for the panel's duration mode (None = until cleared)."""
    s = settings.clamped()
    if s.duration_mode == "tap":
        return TAP_DURATION_S
    if s.duration_mode == "hold":
        return s.hold_s
    return None


def _unit(v) -> np.ndarray | None:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        return None
    n = float(np.linalg.norm(a))
    return a / n if n > 1e-12 else None


def click_push(
    hit_link: str | None,
    hit_point_world,
    ray_direction_world,
    settings: PushSettings,
    pushable_links: frozenset[str] | set[str],
) -> PushCommand | None:
    """Turn a click into a push into the surface along the view ray, or None.

    A click that hits nothing, hits the floor/sky (no link), hits a link that cannot be pushed,
    or carries a degenerate ray gives None: such a click must do nothing.
    """
    if hit_link is None or hit_link not in pushable_links or hit_point_world is None:
        return None
    d = _unit(ray_direction_world)
    p = np.asarray(hit_point_world, dtype=float).reshape(-1)
    if d is None or p.shape != (3,) or not np.all(np.isfinite(p)):
        return None
    s = settings.clamped()
    if s.magnitude_n <= 0.0:
        return None
    f = d * s.magnitude_n
    return PushCommand(
        link=hit_link,
        point_world=tuple(float(x) for x in p),
        force_world=tuple(float(x) for x in f),
        duration_s=duration_for(s),
        profile=s.profile,
    )


def drag_force(start_world, end_world, settings: PushSettings) -> np.ndarray:
    """Force of a Ctrl/Cmd-drag: along the drag, growing linearly with its length, capped.

    Args:
        start_world: (3,) grab point on the body [m].
        end_world: (3,) pointer on the camera-aligned drag plane [m].

    Returns:
        (3,) force in the world frame [N].
    """
    s = settings.clamped()
    a = np.asarray(start_world, dtype=float).reshape(3)
    b = np.asarray(end_world, dtype=float).reshape(3)
    delta = b - a
    if not np.all(np.isfinite(delta)):
        return np.zeros(3)
    f = s.drag_gain_n_per_m * delta
    n = float(np.linalg.norm(f))
    if n > s.drag_max_n:
        f *= s.drag_max_n / n
    return f


def pick_hit(
    clicked_link: str | None,
    ray_link: str | None,
    ray_point_world,
    fallback_point_world,
) -> tuple[str | None, np.ndarray | None]:
    """Reconcile the drawn mesh the user clicked with the ray cast on the collision geometry.

    The push must land on the geometry the simulation and estimator use. If the ray cast on that
    geometry hits a link, that hit wins (it is the true surface point). If it hits nothing or only
    the floor although a drawn link was clicked (the visual mesh sticks out of the collision
    hull), use the fallback point on the clicked link's collision geometry, when there is one.
    """
    if ray_link is not None and ray_point_world is not None:
        return ray_link, np.asarray(ray_point_world, dtype=float)
    if clicked_link is not None and fallback_point_world is not None:
        return clicked_link, np.asarray(fallback_point_world, dtype=float)
    return None, None


def rebuild_needed(current: dict, requested: dict) -> bool:
    """Whether changing robot/mode/sensors requires a new simulation (any of them differs)."""
    return any(current.get(k) != requested.get(k) for k in ("robot", "mode", "sensors"))
