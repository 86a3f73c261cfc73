"""Static friction as a bounded unknown: the friction band (``EstimatorConfig.stiction_band``).

The band. A joint at rest holds any friction torque up to its Coulomb term: MuJoCo's
``frictionloss``, and a real gearbox, give whatever torque in [-c_i, c_i] keeps the joint still.
The calibration's smooth model c tanh(qd / v_s) + b qd gives about zero there (the band's
centre), so the residual generalized force of a joint at rest is

    r_i = tau_ext_i + f_i + n_i,     f_i in [-c_i, c_i] unknown,  n_i noise of std sigma_i,

(docs/CONTRACTS: a joint is *at rest* when |qd_i| < v_s, the calibration's smoothing
velocity; ``rest_band``). A joint sliding faster has its friction compensated (f_i = 0 up to
the calibration's error), and the free-flyer's six rows have none.

Identification with the band. For a hypothesis tau_ext = A w (A = J_C^T on the rows used, w
the contact wrenches) the residual e = r - A w must be friction plus noise. The negative
log-likelihood of e_i under f_i uniform in the band and Gaussian noise is, up to a constant,
flat for |e_i| <= c_i and (|e_i| - c_i)^2 / (2 sigma_i^2) beyond it (exactly so for
sigma_i << c_i). Its minimisers form a convex set (every w whose residuals all lie within the
bands, when there is one); a small centring prior picks one point of it: the friction is more
likely small than at the band's edge. The loss, in units of noise, is

    L(w) = sum_i dz_i(e_i)^2 / sigma_i^2  +  mu sum_i e_i^2 / s_i^2,
    dz_i(e) = sign(e) max(0, |e| - c_i),     s_i^2 = sigma_i^2 + c_i^2 / 3,

(s_i^2: the variance of noise plus a friction spread uniformly over the band; mu = ``PRIOR``
small, so the centring decides only among the w the dead zone cannot tell apart). With c = 0
every row is plain weighted least squares with weights (1 + mu) / sigma_i^2: the answer is the
ordinary fit.

Solver (numpy only). L is convex and piecewise quadratic: on a set O of rows outside their
bands with signs s_i = sign(e_i), row i contributes (e_i - s_i c_i)^2 / sigma_i^2 +
mu e_i^2 / s_i^2 = h_i (e_i - t_i)^2 + const with

    h_i = 1 / sigma_i^2 + mu / s_i^2,     t_i = (s_i c_i / sigma_i^2) / h_i,

and a row inside its band h_i = mu / s_i^2, t_i = 0. The minimiser of that quadratic is the
weighted least squares sqrt(h) A w = sqrt(h) (r - t) (a Newton step: the quadratic is L's own
second-order model where O does not change). Newton steps from the plain weighted fit, each
followed by a backtracking line search on L itself (L is only C^1 at the band edges), stop
when O and the signs repeat after a full step: then the step is the exact minimiser (finite
termination, as an active-set method), or when L stops decreasing (rows that sit on a band
edge can make the active set alternate). ``band_lstsq``.

Hypothesis comparison with the band. A residual within the band is no evidence against a
hypothesis: the dead-zone part of L, chi2_band = sum_i dz_i(e_i)^2 / sigma_i^2 at the band
fit, is what a comparison of hypotheses reads (``BandFit.chi2``). Where it cannot tell two
bodies apart (the G1 pelvis against a hip link whose extra rows sit within friction), the
evidence of a linear-Gaussian hypothesis prefers the one that predicts the data more
specifically: with a Gaussian prior of scale lambda on each wrench component,

    -2 log p(r | C) = chi2_min + log det(I + lambda^2 A^T S^-2 A) + const,

(S = diag(s)); the log-determinant (``occam``) grows with every row a body's wrench moves at
the rows' precision, so a hip link that would push torques onto joints that show none within
their bands pays for it. ``estimator.weighting.best_guesses`` uses chi2_band + occam.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .isolation.linalg import lstsq_rank

PRIOR = 1e-2  # mu: weight of the centring prior relative to the dead zone's
MAX_NEWTON = 30  # Newton steps of ``band_lstsq`` (each one weighted least squares)
STALL = 1e-12  # relative decrease of L below which the Newton steps stop
WRENCH_SCALE = 100.0  # lambda [N, N m]: prior scale of a wrench component in ``occam``


def rest_band(coulomb: np.ndarray, qd: np.ndarray, smoothing_velocity: float) -> np.ndarray:
    """(nj,) the friction band half-width c_i of each joint at rest (|qd_i| < v_s), else 0.

    Args:
        coulomb: (nj,) Coulomb friction c [N m] (``Calibration.coulomb``).
        qd: (nj,) joint velocities [rad/s].
        smoothing_velocity: v_s [rad/s] (``Calibration.smoothing_velocity``).
    """
    return np.where(np.abs(qd) < smoothing_velocity, np.asarray(coulomb, dtype=float), 0.0)


def dead_zone(e: np.ndarray, band: np.ndarray) -> np.ndarray:
    """dz(e) = sign(e) max(0, |e| - c): the part of a residual no friction in the band explains."""
    return np.sign(e) * np.maximum(0.0, np.abs(e) - band)


@dataclass(kw_only=True)
class BandFit:
    """The friction-band fit of r ~ A w (module docstring).

    Attributes:
        w: the minimiser of L.
        resid: r - A w.
        chi2: sum_i dz_i(resid_i)^2 / sigma_i^2: the misfit no friction in the bands explains
            [units of noise squared].
        loss: L(w) (chi2 plus the centring prior).
        outside: rows outside their bands at w.
        rank: numerical rank of the last weighted least squares.
        iterations: Newton steps taken.
    """

    w: np.ndarray
    resid: np.ndarray
    chi2: float
    loss: float
    outside: np.ndarray
    rank: int
    iterations: int


def band_loss(e, band, sigma, prior: float = PRIOR) -> float:
    """L in terms of the residual e (module docstring)."""
    s2 = sigma * sigma + band * band / 3.0
    d = dead_zone(e, band)
    return float(d @ (d / (sigma * sigma)) + prior * (e @ (e / s2)))


def band_lstsq(
    a: np.ndarray,
    r: np.ndarray,
    band: np.ndarray,
    sigma: np.ndarray,
    prior: float = PRIOR,
    rel_tol: float = 1e-3,
) -> BandFit:
    """min_w L(w), L = sum dz(r - A w)^2 / sigma^2 + prior sum (r - A w)^2 / s^2 (see module).

    Args:
        a: (m, n) the stacked generalized forces of the unknowns (J_C^T on the rows used).
        r: (m,) residual generalized force on those rows [N, N m].
        band: (m,) half-width c_i >= 0 of each row's friction band (0: no band).
        sigma: (m,) noise of each row, > 0.
        prior: mu > 0, the centring prior's weight.
        rel_tol: relative rank tolerance of each weighted least squares (``lstsq_rank``).
    """
    a = np.asarray(a, dtype=float)
    r = np.asarray(r, dtype=float)
    band = np.asarray(band, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    if not (prior > 0.0):
        raise ValueError(f"band_lstsq: prior must be > 0, got {prior!r}")
    inv_var = 1.0 / (sigma * sigma)
    centre = prior / (sigma * sigma + band * band / 3.0)

    def weighted(outside: np.ndarray, signs: np.ndarray):
        h = centre + outside * inv_var
        t = np.where(outside, signs * band * inv_var / h, 0.0)
        root = np.sqrt(h)
        w, rank, _, _ = lstsq_rank(a * root[:, None], root * (r - t), rel_tol)
        return w, rank

    def loss(w: np.ndarray) -> float:
        return band_loss(r - a @ w, band, sigma, prior)

    # start: every row outside its band with the sign of its plain residual; with no band
    # this one step is the answer
    w, rank = weighted(np.ones(len(r), dtype=bool), np.zeros(len(r)))
    e = r - a @ w
    outside, signs = np.abs(e) > band, np.sign(e)
    value = loss(w)
    steps = 0
    while steps < MAX_NEWTON:
        steps += 1
        w_new, rank = weighted(outside, signs)
        step = w_new - w
        t, new_value = 1.0, loss(w_new)
        while new_value > value and t > 1e-6:  # backtrack: L is only C^1 at the band edges
            t *= 0.5
            new_value = loss(w + t * step)
        if new_value > value:
            break
        w = w + t * step
        gain, value = value - new_value, new_value
        e = r - a @ w
        o_new, s_new = np.abs(e) > band, np.sign(e)
        same = np.array_equal(o_new, outside) and np.array_equal(s_new[o_new], signs[o_new])
        outside, signs = o_new, s_new
        if same and t == 1.0:
            break  # the quadratic of this active set is L's, and w is its minimiser
        if gain <= STALL * (1.0 + value):
            break  # (rows that sit on their band edge: L no longer decreases)
    d = dead_zone(e, band)
    return BandFit(
        w=w,
        resid=e,
        chi2=float(d @ (d * inv_var)),
        loss=value,
        outside=outside,
        rank=rank,
        iterations=steps,
    )


def occam(a: np.ndarray, band: np.ndarray, sigma: np.ndarray, scale: float = WRENCH_SCALE):
    """log det(I + lambda^2 A^T S^-2 A), S^2 = sigma^2 + c^2 / 3: the Occam term of a
    linear-Gaussian hypothesis's evidence (module docstring)."""
    root = 1.0 / np.sqrt(sigma * sigma + band * band / 3.0)
    b = a * (scale * root)[:, None]
    sign, logdet = np.linalg.slogdet(np.eye(a.shape[1]) + b.T @ b)
    return float(logdet) if sign > 0 else math.inf
