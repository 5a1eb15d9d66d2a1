"""The Student-t quantile of the batch-means intervals, without importing scipy.special.

Why not ``scipy.special.stdtrit``: importing it loads scipy's array-API layer, 0.15-0.7 s
of CPU per command on the 2-core test machine, for one number per identification. For the
integer degrees of freedom a batch count gives, the t distribution's CDF is a finite sum
of powers of cos(theta) (Abramowitz & Stegun 26.7.3-4), so the quantile is found to
rounding by safeguarded Newton steps on it; above :data:`CLOSED_FORM_MAX_DOF` degrees of
freedom (and for non-integer ones) scipy's ``stdtrit`` is used. Tested against
``stdtrit`` to 1e-12 relative (tests/test_student.py). Both batch-means intervals use it:
the fit's (:mod:`forcestate.fit.uncertainty`) and the selection's (:mod:`forcestate.fit.relevance`).
"""

from __future__ import annotations

import math

__all__ = ["CLOSED_FORM_MAX_DOF", "CLOSED_FORM_MAX_PROBABILITY", "t_quantile"]

CLOSED_FORM_MAX_DOF = 400  # the series has dof/2 terms; beyond, scipy's stdtrit
# P(|T| < t) = 2p - 1 is computed directly, so its complement loses digits as p -> 1:
# past this p (an upper tail of 1e-4) scipy's stdtrit, which works on the tail
CLOSED_FORM_MAX_PROBABILITY = 0.9999


def _central_probability(t: float, dof: int) -> float:
    """P(|T| < t) for T ~ Student-t with integer ``dof`` >= 1 (A&S 26.7.3-4), t >= 0."""
    theta = math.atan(t / math.sqrt(dof))
    sine, cosine = math.sin(theta), math.cos(theta)
    c2 = cosine * cosine
    if dof % 2 == 1:  # odd: (2/pi)(theta + sin cos (1 + 2/3 c^2 + 2.4/(3.5) c^4 + ...))
        if dof == 1:
            return 2.0 * theta / math.pi
        term, total = cosine, cosine
        for k in range(1, (dof - 3) // 2 + 1):
            term *= c2 * (2.0 * k) / (2.0 * k + 1.0)
            total += term
        return 2.0 / math.pi * (theta + sine * total)
    term, total = 1.0, 1.0  # even: sin (1 + 1/2 c^2 + 1.3/(2.4) c^4 + ...)
    for k in range(1, (dof - 2) // 2 + 1):
        term *= c2 * (2.0 * k - 1.0) / (2.0 * k)
        total += term
    return sine * total


def _density(t: float, dof: int) -> float:
    """The Student-t probability density at t."""
    log_norm = math.lgamma((dof + 1) / 2) - math.lgamma(dof / 2) - 0.5 * math.log(dof * math.pi)
    return math.exp(log_norm - (dof + 1) / 2 * math.log1p(t * t / dof))


def t_quantile(dof: float, probability: float) -> float:
    """The ``probability`` quantile of Student's t with ``dof`` degrees of freedom.

    Parameters
    ----------
    dof : float
        Degrees of freedom (> 0); integers up to :data:`CLOSED_FORM_MAX_DOF` use the closed
        form, others ``scipy.special.stdtrit``.
    probability : float
        Lower-tail probability; in (0.5, :data:`CLOSED_FORM_MAX_PROBABILITY`] for the
        closed form (e.g. 0.975 for a 95 % two-sided interval).

    Returns
    -------
    float
        t with P(T <= t) = ``probability``, as ``scipy.special.stdtrit(dof, probability)``.
    """
    integer = float(dof).is_integer() and 1 <= dof <= CLOSED_FORM_MAX_DOF
    if not integer or not 0.5 < probability <= CLOSED_FORM_MAX_PROBABILITY:
        from scipy.special import stdtrit

        return float(stdtrit(dof, probability))
    dof = int(dof)
    target = 2.0 * probability - 1.0  # P(|T| < t)
    low, high = 0.0, 1.0
    while _central_probability(high, dof) < target:  # bracket the root
        low, high = high, 2.0 * high
    t = 0.5 * (low + high)
    for _ in range(200):
        error = _central_probability(t, dof) - target
        if error > 0:
            high = t
        else:
            low = t
        step = error / (2.0 * _density(t, dof))
        candidate = t - step
        if not low < candidate < high:  # Newton left the bracket: bisect
            candidate = 0.5 * (low + high)
        if abs(candidate - t) <= 4 * math.ulp(t) or high - low <= 4 * math.ulp(high):
            return candidate
        t = candidate
    return t
