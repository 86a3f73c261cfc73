"""Ground-truth types: every external contact on the robot and the true generalized force."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

KINDS = ("push", "floor", "table", "impactor", "mount")


@dataclass(frozen=True, kw_only=True)
class TrueContact:
    """One external contact acting on the robot during a tick.

    Attributes:
        link: URDF link touched.
        point_world: (3,) contact point, world [m].
        wrench_world: (6,) force [N] and moment about ``point_world`` [N m] exerted ON the robot,
            world axes.
        kind: "push", "floor", "table", "impactor" or "mount" (fixed mode: the wrench that
            holds the base, at the base origin).
        source: push name / id, impactor name, "floor" or table name.
    """

    link: str
    point_world: np.ndarray
    wrench_world: np.ndarray
    kind: str
    source: str


@dataclass(frozen=True, kw_only=True)
class GroundTruth:
    """What really acted on the robot during the tick that starts at ``t``.

    Attributes:
        t: tick time [s] (same as ``Measurement.t`` of the tick).
        contacts: every external contact (pushes included).
        tau_ext: (nv,) true generalized external force, Pinocchio local convention [N, N m]
            (MuJoCo qfrc_constraint of the robot dofs + generalized force of the pushes, mapped
            by T). In "fixed" mode the base rows are the total external wrench on the base,
            mount included (the base does not move: its rows of M a + b).
    """

    t: float
    contacts: tuple[TrueContact, ...]
    tau_ext: np.ndarray
