"""Compare estimates with the truth for the metrics readout (no estimation math here).

Links are compared by rigid body: several URDF links ride on the same joint (wrist F/T link and
gripper parts on the last arm joint), so "right link" means "same Pinocchio joint".
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True, kw_only=True)
class ContactScore:
    """Score of one true push against the estimate.

    Attributes:
        link_true: URDF link pushed.
        link_est: URDF link of the matched estimated contact (None if no estimate on that body).
        link_ok: estimated body == true body.
        detected: the estimator flags a collision.
        isolated: the matched estimate found a point on the geometry.
        position_error_mm: |p_est - p_true| [mm] (None if not matched or not isolated).
        force_error_pct: |f_est - f_true| / |f_true| * 100 [%] (None if not matched).
        detection_delay_ms: first detection after the push started [ms] (None if not yet).
        force_true_n: |f_true| [N].
        force_est_n: |f_est| [N] (None if not matched).
    """

    link_true: str
    link_est: str | None
    link_ok: bool
    detected: bool
    isolated: bool
    position_error_mm: float | None
    force_error_pct: float | None
    detection_delay_ms: float | None
    force_true_n: float
    force_est_n: float | None


def same_body(robot, link_a: str, link_b: str) -> bool:
    """Whether two URDF links are the same rigid body (same joint) for the estimator."""
    if link_a == link_b:
        return True
    try:
        return robot.link_joint_id(link_a) == robot.link_joint_id(link_b)
    except (AttributeError, KeyError, ValueError, Exception):
        return False


def score_push(
    robot,
    link_true: str,
    point_true_world,
    force_true_world,
    estimate,
    detection_delay_s: float | None,
) -> ContactScore:
    """Score one true push against an estimate (the estimate may be None)."""
    f_true = np.asarray(force_true_world, dtype=float)
    p_true = np.asarray(point_true_world, dtype=float)
    fn = float(np.linalg.norm(f_true))
    detected = bool(getattr(estimate, "detected", False)) if estimate is not None else False
    match = None
    if estimate is not None:
        candidates = [c for c in estimate.contacts if same_body(robot, c.link, link_true)]
        if candidates:
            match = min(
                candidates, key=lambda c: float(np.linalg.norm(np.asarray(c.point_world) - p_true))
            )
    delay = None if detection_delay_s is None else 1e3 * detection_delay_s
    if match is None:
        return ContactScore(
            link_true=link_true,
            link_est=None,
            link_ok=False,
            detected=detected,
            isolated=False,
            position_error_mm=None,
            force_error_pct=None,
            detection_delay_ms=delay,
            force_true_n=fn,
            force_est_n=None,
        )
    f_est = np.asarray(match.wrench_world, dtype=float)[:3]
    isolated = bool(getattr(match, "isolated", True))
    pos_err = 1e3 * float(np.linalg.norm(np.asarray(match.point_world) - p_true))
    f_err = 100.0 * float(np.linalg.norm(f_est - f_true)) / fn if fn > 1e-9 else None
    return ContactScore(
        link_true=link_true,
        link_est=match.link,
        link_ok=True,
        detected=detected,
        isolated=isolated,
        position_error_mm=pos_err if isolated else None,
        force_error_pct=f_err,
        detection_delay_ms=delay,
        force_true_n=fn,
        force_est_n=float(np.linalg.norm(f_est)),
    )
