"""A sphere thrown at a link (free body, gravity compensated so it flies straight)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class Impact:
    """A throw of an impactor sphere at a link.

    The sphere is placed ``distance`` [m] before the aim point (the centre of the link's
    collision geometry at launch time plus ``offset_world``) and launched along ``direction``.

    Attributes:
        link: URDF link aimed at.
        direction: (3,) travel direction, world axes (normalised internally).
        speed: [m/s]; start: launch time [s]; distance: [m]; radius: [m]; mass: [kg].
        offset_world: (3,) aim point offset from the link geometry centre, world [m].
        name: label used in reports.
    """

    link: str
    direction: tuple[float, float, float] = (-1.0, 0.0, 0.0)
    speed: float = 1.0
    start: float = 0.0
    distance: float = 0.15
    radius: float = 0.05
    mass: float = 2.0
    offset_world: tuple[float, float, float] = (0.0, 0.0, 0.0)
    name: str = ""
