"""The joint-torque path under noise: rows weighted by their noise, a window over a push.

Weighted rows (``EstimatorConfig.weighted_rows``). The joint-torque path solves
tau = J_C^T W in the least-squares sense and compares hypotheses by their residuals. Its rows
mix units and noise levels: on a standing TALOS with realistic sensors the base force rows carry
about 5 N of noise (joint-velocity noise through the mass matrix's base-joint coupling, times
the observer's gain), the arm joints about 0.3 N m. A plain residual norm is then the base
rows' noise, and the joint rows that tell one arm link from the next hardly count. With each
row divided by its noise sigma_k (a diagonal generalized least squares, S = diag(1 / sigma))

    S tau = S J_C^T W,

the residual norm squared is a chi-square-like sum in units of noise, the wrenches are the
best linear unbiased ones for independent rows, and rows of a noisy base twist count for as
little as they deserve. Thresholds scale alike (|tau_k| > thr_k is the same test for S tau),
so which rows are over threshold does not change. sigma comes from ``NoiseTracker`` (the
measured noise of each row while no contact is detected), with the nominal threshold divided
by ``threshold_sigma`` as its floor; for a mean over the window the white part shrinks and the
calibration's Coulomb friction stays (``row_sigma_isolation``). Measured on TALOS and G1
standing (noise, friction, offsets, calibrated): it lowers the wrong-link share on some arm
pushes but raises position and force errors on most, because the errors that dominate during a
push (static friction, calibration errors in the leg joints passed on through the feet's
wrenches) are not the idle noise the weights come from; section 7's 'after' leaves it off.

Best guesses (``EstimatorConfig.best_guess_chi2``). Where several bodies explain the data
within the search's tolerance (twice the smallest residual), the search shows the contact as a
best guess on the body furthest out along the tree (the paper's last body over threshold).
Under noise that is often a saturated hypothesis: a hip link next to a planted leg has as many
unknowns as the rows it moves and fits anything, so it beats a pelvis push that leaves the
noise as its residual. In units of noise the comparison is a likelihood ratio: each rival is
refitted in place of the guess, and the guess goes to the smallest chi-square if it is lower
than the current guess's by ``CHI2_MARGIN``. The contact stays a guess either way. With
``EstimatorConfig.stiction_band`` the cost is the misfit beyond the friction bands plus an
Occam term (``estimator.stiction``), and ``band_identify`` re-solves every contact's wrench with
the band after the search.

Window (``EstimatorConfig.isolation_window``). Identification is linear in tau: while one
contact acts unchanged, the mean of the residual over n samples carries the same contact with
its white noise divided by sqrt(n) (the observer's output is correlated over about 1 / K_O,
so the gain is sqrt(n K_O dt) or so). The window restarts when detection starts and whenever a
row leaves the window's mean by more than ``threshold_sigma`` of its noise (the contact
changed: its onset, a moving force); it keeps at most ``isolation_window`` seconds. A long
window lags a robot that sways under the push (its mean mixes residuals of configurations the
current Jacobians do not describe), and under joint-velocity noise the restart rule hardly ever
fires: section 7 uses 10 ms (docs/evaluation/sensors/README.md, session 10).
"""

from __future__ import annotations

from collections import deque
from contextlib import contextmanager

import numpy as np

# a rival body takes the best guess when its contact's chi-square is lower by this much
# (about 3 sigma for the one number the two hypotheses differ by)
CHI2_MARGIN = 9.0


def row_sigma_floor(nominal_thresholds: np.ndarray, sigma_multiple: float) -> np.ndarray:
    """(nv,) the smallest noise a row is credited with: nominal threshold / threshold_sigma."""
    return np.asarray(nominal_thresholds, dtype=float) / float(sigma_multiple)


def row_sigma_isolation(sigma: np.ndarray, samples: int, bias: np.ndarray) -> np.ndarray:
    """(nv,) the error of each row of a mean over ``samples`` samples [N, N m].

    sigma is the noise of one sample; the observer's output is correlated over about two
    samples at K_O dt = 0.5 (an AR(1) with pole 1 - K_O dt = 0.5 has a long-run variance three
    times its variance), so the mean of n samples keeps sigma^2 min(1, 3 / n). ``bias`` is
    what no average removes: static friction, a torque anywhere in [-c, c] on a joint at rest
    (uniform: c / sqrt(3)); the free-flyer's rows have none.
    """
    return np.sqrt(sigma * sigma * min(1.0, 3.0 / max(1, samples)) + bias * bias)


class ResidualWindow:
    """Mean of the residual generalized force since the contact last changed.

    Args:
        samples: most samples averaged (``isolation_window / dt``, at least 1).
        sigma_multiple: a row further than this many sigma from the mean restarts the window.
    """

    def __init__(self, samples: int, sigma_multiple: float) -> None:
        self.samples = max(1, int(samples))
        self.k = float(sigma_multiple)
        self._buf: deque[np.ndarray] = deque()
        self._sum: np.ndarray | None = None

    def reset(self) -> None:
        self._buf.clear()
        self._sum = None

    def __len__(self) -> int:
        return len(self._buf)

    def __call__(self, tau: np.ndarray, detected: bool, sigma: np.ndarray) -> np.ndarray:
        """The residual to isolate from: ``tau`` itself when nothing is detected (the window
        restarts), else the mean over the window with ``tau`` added.

        Args:
            tau: (nv,) residual generalized force of this sample [N, N m].
            detected: whether any row is over its threshold this sample.
            sigma: (nv,) noise of each row [N, N m], > 0.
        """
        if not detected:
            self.reset()
            return tau
        if self._sum is not None:
            mean = self._sum / len(self._buf)
            if np.any(np.abs(tau - mean) > self.k * sigma):
                self.reset()  # the contact changed: start over from this sample
        x = np.array(tau, dtype=float)
        if self._sum is None:
            self._sum = x.copy()
        else:
            self._sum += x
        self._buf.append(x)
        if len(self._buf) > self.samples:
            self._sum -= self._buf.popleft()
        return self._sum / len(self._buf)


@contextmanager
def weighted_rows(iso, scale: np.ndarray, on: bool = True):
    """Within: the isolator's Jacobians and row thresholds carry the row weights ``scale``
    (the caller scales tau alike); restored after."""
    if not on:
        yield
        return
    thresholds = iso.row_threshold.copy()
    iso.set_row_scale(scale)
    iso.row_threshold *= scale  # (in place: the base and joint thresholds are views)
    try:
        yield
    finally:
        iso.set_row_scale(None)
        iso.row_threshold[:] = thresholds


def best_guesses(
    iso, res, tau_w: np.ndarray, rows, joints, allowed_links, band=None, sigma=None
) -> None:
    """Re-choose the body of each best guess in ``res`` (a ``PathResult``) by chi-square.

    Args:
        tau_w: (nv,) the weighted residual (tau / sigma); the isolator is weighted alike.
            With ``band`` (``EstimatorConfig.stiction_band``): the plain residual, and each
            body's cost is the friction-band misfit plus the Occam term of its hypothesis
            (``estimator.stiction``: a residual within the band is no evidence against it).
        band, sigma: (nv,) friction band half-widths and noise of each row (plain rows).
    """
    from .isolation.search import Candidate
    from .stiction import band_lstsq, occam

    robot = iso.robot
    known = {c.link: c for c in iso.known}
    tau_rows, thr_rows = tau_w[rows], iso.row_threshold[rows]
    active = iso.active_joints(tau_w, joints)

    def cost(cands) -> tuple[float, np.ndarray]:
        """(chi-square of the hypothesis ``cands``, the last body's wrench (6,))."""
        if band is None:
            f = iso.fit_set(cands, rows, tau_rows, thr_rows, {})
            return f.resid_norm**2, f.w[-6:]
        a = np.concatenate([iso.jacobian_world(c.joint)[:, rows] for c in cands]).T
        fit = band_lstsq(a, tau_rows, band[rows], sigma[rows], rel_tol=iso.config.rank_tolerance)
        return fit.chi2 + occam(a, band[rows], sigma[rows]), fit.w[-6:]

    for k, c in enumerate(res.contacts):
        if not (c.guess and c.alternatives):
            continue
        others = []
        for i, o in enumerate(res.contacts):
            if i == k:
                continue
            if o.kind == "end_effector" and o.link in known:
                others.append(known[o.link])
            else:
                others.append(Candidate(joint=o.body_joint, kind="free", link=o.link))
        bodies = [c.body_joint] + [robot.link_joint_id(a) for a in c.alternatives]
        chi2 = {}
        wrenches = {}
        for b in dict.fromkeys(bodies):
            cand = Candidate(joint=b, kind="free", link=robot.joint_first_link(b))
            chi2[b], wrenches[b] = cost([*others, cand])
        best = min(chi2, key=chi2.get)
        if best == c.body_joint or chi2[best] + CHI2_MARGIN > chi2[c.body_joint]:
            continue
        wk = wrenches[best]
        taken = {o.joint for o in others}
        following = iso.pieces_following(best, active, taken, allowed_links)
        point, piece, x0, d, _ = iso.isolate_line(wk, following)
        rivals = [(b, None, None) for b in chi2 if b != best]
        cand = Candidate(joint=best, kind="free", link=robot.joint_first_link(best))
        res.contacts[k] = iso.guess_contact(
            cand, wk, c.method, c.segment, point, piece, x0, d, following, rivals
        )


def band_identify(iso, contacts, tau: np.ndarray, rows, band, sigma) -> None:
    """Re-solve the wrenches of ``contacts`` with the friction band (``estimator.stiction``).

    Unknowns as in ``Identification.identify``: a force at the point of an isolated contact
    (``collision``), a 6D wrench at a known end effector, and a 6D wrench on the body of a best
    guess or an un-isolated contact (reported about its point, or the world origin without
    one). The rows are the plain residual's; ``band``, ``sigma``: (nv,) each row's friction
    band half-width and noise.
    """
    from .isolation.identification import force_map, wrench_about
    from .stiction import band_lstsq

    if not contacts:
        return
    cols, sizes = [], []
    for c in contacts:
        jw_t = iso.jacobian_world(c.body_joint)[:, rows].T
        if c.kind == "collision":
            cols.append(jw_t @ force_map(c.point_world))  # f at p: (J_lin^T + J_ang^T [p]x) f
            sizes.append(3)
        else:
            cols.append(jw_t)
            sizes.append(6)
    a = np.concatenate(cols, axis=1)
    fit = band_lstsq(a, tau[rows], band[rows], sigma[rows], rel_tol=iso.config.rank_tolerance)
    k = 0
    for c, n in zip(contacts, sizes, strict=True):
        x = fit.w[k : k + n]
        k += n
        if n == 3:
            c.wrench_world = np.concatenate([x, np.zeros(3)])
        elif np.all(np.isfinite(c.point_world)):
            c.wrench_world = wrench_about(x, c.point_world)
        else:
            c.wrench_world = x.copy()
