"""Automatic term selection: forward-backward stepwise regression with BIC.

Criterion
---------
For a candidate set with k fitted quantities (coefficients, free shape
parameters, and the mass when it is fitted) and residual sum of squares RSS
over n samples,

    BIC = n_eff log(RSS / n) + k log(n_eff),      n_eff = n / tau,

where tau is the integrated autocorrelation time of the residual (Geyer's
initial positive sequence).  The residual of a force-state fit is correlated
(the estimator filters the noise), so the plain BIC with n_eff = n over-fits;
tau is measured once, on the residual of the whole library without its shape
terms (every power, damper and friction term at once: close to the noise).

Search
------
Forward: add the candidate that lowers the BIC most, while any does.
Backward: remove the term whose removal lowers it most, while any does.
Exchange: when neither changes the set, try every one-for-one swap of an
included term for an excluded one (the greedy forward step can take a term such
as kappa, which at one test frequency imitates k1 and b1 together, first and
keep it); the three alternate until none changes the set.  A candidate with a new shape
parameter is scored with that parameter found by variable projection
(:mod:`forcestate.fit.separable`) and the other shape values held; once
accepted, every shape value is re-optimised.

Breakaway rows
--------------
A joint with Stribeck friction that sticks crosses the Stribeck region within a
sample or so, and the samples near zero velocity are not fitted: the slipping
samples carry almost no f_s.  The sticks do.  During a stick the friction holds
the joint, and its largest magnitude, just before the breakaway, is the static
level (f_f + f_s; a Coulomb-only model says f_f).  With ``stick_rows`` the last
sample of every stick joins the fit as one more independent observation, its
design taken at x' -> 0 in the direction of the slip, weighted by the ratio of
the noise levels (sigma_b measured once on the whole plain library).  There the
f_s column is 1 whatever v_s, so a v_s at the lower end of its range (the
Stribeck region all below the fitted samples) is no longer a degenerate f_s.

Collinear alternatives
----------------------
On samples away from zero velocity, f_f_pos 1[x'>0] - f_f_neg 1[x'<0] spans the
same functions as preload + f_f sign(x') (f_f_pos = C + F_F, f_f_neg = F_F - C),
so the two pairs are mutually exclusive: the pair (f_f_pos, f_f_neg) is one
candidate, offered only when neither preload nor f_f is in the model, and it
is never preferred on a tie.  The backward step may also replace the pair by
preload or by f_f alone (a pair added early, before the spring, can be one
friction parameter too many).  b_db needs x_db, shared with k_db.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from forcestate.fit.separable import MAX_SWEEPS, ShapeRange
from forcestate.terms import get_term, shape_names

DEFAULT_LIBRARY = (
    "preload",
    "k1",
    "k2",
    "k3",
    "k4",
    "k5",
    "b1",
    "b2",
    "b3",
    "k_db",
    "b_db",
    "f_f",
    "g",
    "f_s",
    "kappa",
    "f_f_pos",
    "f_f_neg",
)
PAIR = ("f_f_pos", "f_f_neg")
PAIR_ALTERNATIVE = ("preload", "f_f")
STRIBECK = "f_s"
MAX_STEPS = 40
MIN_STICK_ROWS = 8


@dataclass(frozen=True)
class CandidateScore:
    """Why a candidate is in or out.

    Attributes
    ----------
    name : str
        Term name (``f_f_pos+f_f_neg`` for the asymmetric friction pair).
    included : bool
        In the chosen set.
    delta_bic : float
        BIC change of toggling it on the chosen set (removing an included term,
        adding an excluded one); positive means the choice is preferred by this much.
    """

    name: str
    included: bool
    delta_bic: float

    def to_dict(self) -> dict:
        finite = bool(np.isfinite(self.delta_bic))
        return {
            "included": self.included,
            "delta_bic": self.delta_bic if finite else None,
            "degenerate": not finite,
        }


@dataclass(frozen=True)
class Selection:
    """Result of the term selection.

    Attributes
    ----------
    terms : tuple of str
        The chosen terms, in library order.
    shape : dict of str to float
        Their shape values.
    bic : float
        BIC of the chosen set.
    n_effective : float
        n_eff used in the BIC.
    autocorrelation_time : float
        tau [samples].
    scores : tuple of CandidateScore
        Every candidate's score on the chosen set.
    path : tuple of str
        The steps taken (``+k3``, ``-b2``), both stages.
    library : tuple of str
        The candidates.
    """

    terms: tuple
    shape: dict
    bic: float
    n_effective: float
    autocorrelation_time: float
    scores: tuple
    path: tuple
    library: tuple

    def to_dict(self) -> dict:
        return {
            "criterion": "BIC with n_eff = n / tau",
            "chosen": list(self.terms),
            "shape": dict(self.shape),
            "bic": self.bic,
            "n_effective": self.n_effective,
            "autocorrelation_time_samples": self.autocorrelation_time,
            "scores": {s.name: s.to_dict() for s in self.scores},
            "path": list(self.path),
            "library": list(self.library),
        }

    def summary(self) -> str:
        lines = [
            f"term selection (BIC, n_eff = {self.n_effective:.0f}, tau = "
            f"{self.autocorrelation_time:.1f} samples): {', '.join(self.terms)}",
            f"  {'candidate':<16} {'in':>3} {'dBIC':>11}",
        ]
        for s in sorted(self.scores, key=lambda s: (not s.included, -s.delta_bic)):
            lines.append(f"  {s.name:<16} {'yes' if s.included else '':>3} {s.delta_bic:11.4g}")
        if set(PAIR_ALTERNATIVE) <= set(self.terms):
            lines.append(
                "  note: preload + f_f equals asymmetric friction "
                "f_f_pos = C + F_F, f_f_neg = F_F - C"
            )
        return "\n".join(lines)


def autocorrelation_time(residual: np.ndarray) -> float:
    """Integrated autocorrelation time [samples], Geyer's initial positive sequence."""
    r = np.asarray(residual, float) - np.mean(residual)
    n = r.size
    size = 1 << int(np.ceil(np.log2(2 * n)))
    spectrum = np.fft.rfft(r, n=size)
    acov = np.fft.irfft(spectrum * np.conj(spectrum), n=size)[:n] / n
    if acov[0] <= 0:
        return 1.0
    rho = acov / acov[0]
    tau = -1.0
    for start in range(0, n - 1, 2):
        pair = rho[start] + rho[start + 1]
        if pair <= 0:
            break
        tau += 2.0 * pair
    return float(max(tau, 1.0))


def _orthonormal(design: np.ndarray, reference_scale: np.ndarray | None = None) -> np.ndarray:
    """Orthonormal basis of the column space, shape (n_rows, rank).

    Columns are scaled by ``reference_scale`` (their RMS when None) before the QR;
    a direction whose |R_ii| is below 1e-10 sqrt(n_rows) is dropped (collinear).
    """
    n = design.shape[0]
    if design.shape[1] == 0:
        return np.empty((n, 0))
    scale = np.sqrt(np.mean(design**2, axis=0)) if reference_scale is None else reference_scale
    scale = np.where(scale > 0, scale, 1.0)
    basis, triangle = np.linalg.qr(design / scale)
    keep = np.abs(np.diag(triangle)) > 1e-10 * np.sqrt(n)
    return basis[:, keep]


class _Scorer:
    """RSS of candidate sets by projection on cached bases (not part of the API).

    A candidate is the current model (whose orthonormal basis Q and residual r are
    cached) plus a few columns C: RSS = |r - Q2 Q2^T r|^2 with Q2 the basis of
    C - Q Q^T C.  A shape search re-evaluates only the columns that depend on the
    searched shape parameters, O(n k) per evaluation instead of a QR of the design.
    """

    def __init__(self, build, target, extra, ranges, library):
        self.build = build
        self.target = target
        self.extra = extra
        self.ranges = ranges
        plain = [n for n in library if not get_term(n).shape]
        self.plain = dict(zip(plain, build(tuple(plain), {}).T, strict=True)) if plain else {}
        self._bases = {}
        self.open_below = set()  # shape names whose lower bound is not degenerate

    def columns(self, names, shape, *, extra=True):
        out = [self.plain[n] if n in self.plain else self.build((n,), shape)[:, 0] for n in names]
        if extra and self.extra is not None:
            out.append(self.extra)
        return np.column_stack(out) if out else np.empty((self.target.size, 0))

    def _base(self, names, shape):
        key = (names, tuple(sorted((k, shape[k]) for k in shape_names(names))))
        if key not in self._bases:
            if len(self._bases) > 64:
                self._bases.clear()
            basis = _orthonormal(self.columns(names, shape))
            self._bases[key] = (basis, self.target - basis @ (basis.T @ self.target))
        return self._bases[key]

    @staticmethod
    def _with(basis, residual, columns):
        if columns.shape[1] == 0:
            return float(residual @ residual), residual
        scale = np.sqrt(np.mean(columns**2, axis=0))
        extra = _orthonormal(columns - basis @ (basis.T @ columns), scale)
        out = residual - extra @ (extra.T @ residual)
        return float(out @ out), out

    def fit(self, names, shape, search=(), base=None):
        """(rss, shape, residual) with the shape parameters in ``search`` re-optimised.

        ``base`` names the terms whose (cached) basis the candidate extends; the terms
        outside it, and those depending on a searched shape parameter, are the varied
        columns.  The rss is infinite when a searched shape value ends at a bound of
        its range: the term then degenerates into a simpler one already in the
        library (k_db and b_db into k1 and b1 as x_db -> 0, kappa into k1 or b1,
        f_s into f_f).
        """
        names = tuple(names)
        needed = shape_names(names)
        shape = {k: v for k, v in shape.items() if k in needed}
        search = [s for s in needed if s in search or s not in shape]
        base = names if base is None else tuple(base)
        fixed = tuple(n for n in names if n in base and not set(get_term(n).shape) & set(search))
        varied = tuple(n for n in names if n not in fixed)
        basis, residual = self._base(fixed, shape)

        def evaluate(values):
            columns = self.columns(varied, {**shape, **values}, extra=False)
            return self._with(basis, residual, columns)

        if not search:
            rss, out = evaluate({})
            return rss, shape, out
        current = {}
        for name in search:
            grid = self.ranges[name].grid
            current[name] = shape.get(name, float(grid[len(grid) // 2]))
        at_bound = False
        for _sweep in range(MAX_SWEEPS if len(search) > 1 else 1):
            moved = 0.0
            for name in search:
                value, step = _search_one(
                    lambda v, name=name: evaluate({**current, name: v})[0],
                    self.ranges[name],
                )
                moved = max(moved, step(current[name]))
                current[name] = value
            if moved < 1e-6:
                break
        shape.update(current)
        rss, out = evaluate(current)
        for name in search:
            at_bound = at_bound or _near_bound(
                current[name], self.ranges[name], upper_only=name in self.open_below
            )
        return (float("inf") if at_bound else rss), shape, out


def _span(shape_range):
    low = max(shape_range.lower, 1e-300) if shape_range.log_scale else shape_range.lower
    return _to(shape_range.upper, shape_range) - _to(low, shape_range)


def _to(value, shape_range):
    return float(np.log(value)) if shape_range.log_scale else float(value)


def _near_bound(value, shape_range, upper_only=False) -> bool:
    low = max(shape_range.lower, 1e-300) if shape_range.log_scale else shape_range.lower
    pos = _to(value, shape_range)
    gap = _to(shape_range.upper, shape_range) - pos
    if not upper_only:
        gap = min(gap, pos - _to(low, shape_range))
    return gap < 0.01 * _span(shape_range)


def _search_one(objective, shape_range):
    """Grid then bounded Brent on one shape parameter: (value, fraction-of-range moved fn)."""
    grid = shape_range.grid
    profile = np.array([objective(float(g)) for g in grid])
    best = int(np.argmin(profile))
    lo = grid[best - 1] if best > 0 else shape_range.lower
    hi = grid[best + 1] if best < grid.size - 1 else shape_range.upper
    if shape_range.log_scale:
        lo = max(lo, shape_range.lower, 1e-300)

    def back(x):
        return float(np.exp(x)) if shape_range.log_scale else float(x)

    span = _span(shape_range)
    result = minimize_scalar(
        lambda x: objective(back(x)),
        bounds=(_to(lo, shape_range), _to(hi, shape_range)),
        method="bounded",
        options={"xatol": 1e-6 * max(span, 1e-300)},
    )
    value = back(result.x) if result.fun <= profile[best] else float(grid[best])

    def step(previous):
        return abs(_to(value, shape_range) - _to(previous, shape_range)) / max(span, 1e-300)

    return value, step


def _count(names, has_extra) -> int:
    return len(names) + len(shape_names(names)) + int(has_extra)


def _has_level(names) -> bool:
    """A Coulomb level (f_f, or the asymmetric pair) is in ``names``."""
    return "f_f" in names or all(n in names for n in PAIR)


def _moves(current: tuple, library: tuple):
    """Candidate additions (tuples of names) allowed from ``current``.

    The Stribeck excess f_s is offered only on top of a Coulomb level (f_f or the
    pair): alone, f_s sign(x') exp(-(x'/v_s)^2) is a poor stand-in for f_f that the
    greedy search can take first and not leave.
    """
    out = []
    has_pair = any(n in current for n in PAIR)
    has_alt = any(n in current for n in PAIR_ALTERNATIVE)
    for name in library:
        if name in current or name in PAIR:
            continue
        if name in PAIR_ALTERNATIVE and has_pair:
            continue
        if name == STRIBECK and not _has_level(current):
            continue
        out.append((name,))
    if all(n in library for n in PAIR) and not has_pair and not has_alt:
        out.append(PAIR)
    return out


def _removals(current: tuple):
    """Candidate removals; removing the Coulomb level takes f_s with it."""
    out = []
    for name in current:
        if name in PAIR:
            if PAIR not in out and all(n in current for n in PAIR):
                out.append(PAIR)
        else:
            out.append((name,))
    if STRIBECK in current:
        out = [
            (*move, STRIBECK)
            if STRIBECK not in move and not _has_level(tuple(n for n in current if n not in move))
            else move
            for move in out
        ]
    return out


def _ordered(names, library) -> tuple:
    return tuple(n for n in library if n in names)


def _stepwise(scorer, library, n, n_eff, start, shape, path):
    has_extra = scorer.extra is not None

    def bic(rss, names):
        if not np.isfinite(rss):
            return float("inf")
        return n_eff * np.log(max(rss, 1e-300) / n) + _count(names, has_extra) * np.log(n_eff)

    current = _ordered(start, library)
    rss, shape, _ = scorer.fit(current, shape, search=shape_names(current))
    best = bic(rss, current)
    for _ in range(MAX_STEPS):
        changed = False
        while True:  # forward
            trials = []
            for move in _moves(current, library):
                names = _ordered((*current, *move), library)
                new = [s for s in shape_names(names) if s not in shape]
                r, sh, _ = scorer.fit(names, shape, search=new, base=current)
                trials.append((bic(r, names), len(move), move, names, sh))
            if not trials:
                break
            score, _, move, names, sh = min(trials, key=lambda t: (t[0], t[1]))
            if score >= best:
                break
            rss, shape, _ = scorer.fit(names, sh, search=shape_names(names))
            current, best, changed = names, bic(rss, names), True
            path.append("+" + "+".join(move))
        while current:  # backward
            trials = []
            for move in _removals(current):
                names = tuple(n for n in current if n not in move)
                r, sh, _ = scorer.fit(names, shape)
                trials.append((bic(r, names), "-" + "+".join(move), names, sh))
            if all(n in current for n in PAIR):  # the pair may be one friction term too many
                rest = tuple(n for n in current if n not in PAIR)
                for alternative in PAIR_ALTERNATIVE:
                    if alternative in library and _has_level((*rest, alternative)) >= (
                        STRIBECK in rest
                    ):
                        names = _ordered((*rest, alternative), library)
                        r, sh, _ = scorer.fit(names, shape)
                        label = f"-{'+'.join(PAIR)}+{alternative}"
                        trials.append((bic(r, names), label, names, sh))
            score, label, names, sh = min(trials, key=lambda t: t[0])
            if score >= best:
                break
            rss, shape, _ = scorer.fit(names, sh, search=shape_names(names))
            current, best, changed = names, bic(rss, names), True
            path.append(label)
        if not changed:  # exchange: one term (or the pair) out, another in
            trials = []
            for out_move in _removals(current):
                rest = tuple(n for n in current if n not in out_move)
                for in_move in _moves(rest, library):
                    if set(in_move) & set(out_move):
                        continue
                    names = _ordered((*rest, *in_move), library)
                    new = [x for x in shape_names(names) if x not in shape_names(rest)]
                    r, sh, _ = scorer.fit(names, shape, search=new, base=rest)
                    label = f"~{'+'.join(out_move)}>{'+'.join(in_move)}"
                    trials.append((bic(r, names), label, names, sh))
            if trials:
                score, label, names, sh = min(trials, key=lambda t: t[0])
                if score < best:
                    rss, shape, _ = scorer.fit(names, sh, search=shape_names(names))
                    current, best, changed = names, bic(rss, names), True
                    path.append(label)
        if not changed:
            break
    return current, shape, best, bic


def select_terms(
    build_design: Callable[[tuple, Mapping], np.ndarray],
    target: np.ndarray,
    ranges: Mapping,
    *,
    library=DEFAULT_LIBRARY,
    extra_column: np.ndarray | None = None,
    stick_rows: tuple | None = None,
) -> Selection:
    """Choose the terms of a force-state model by stepwise BIC.

    Parameters
    ----------
    build_design : callable
        ``build_design(names, shape) -> ndarray (n_used, len(names))``: design columns
        of the named terms on the fitted samples.
    target : ndarray, shape (n_used,)
        Fitted force [N] (F_T for a fixed mass, F when the mass is fitted).
    ranges : mapping of str to ShapeRange
        Search range of every shape parameter the library needs.
    library : sequence of str
        Candidate terms.
    extra_column : ndarray, shape (n_used,), optional
        A column always in the model (the acceleration, when the mass is fitted).
    stick_rows : (callable, ndarray), optional
        ``(build_stick(names, shape) -> ndarray (m, len(names)), stick_target)``:
        the breakaway rows of :func:`breakaway_samples` (the design at the static
        level, x' -> 0 in the direction of the slip).  They join the fitted samples
        with weight sqrt(tau) sigma / sigma_b (sigma_b their residual scatter on the
        whole plain library), each counting as one independent observation.

    Returns
    -------
    Selection
    """
    library = tuple(library)
    target = np.asarray(target, float)
    ranges = {  # a coarser start grid keeps the many candidate searches affordable
        k: ShapeRange(v.lower, v.upper, v.grid[::2], v.log_scale) for k, v in ranges.items()
    }
    scorer = _Scorer(build_design, target, extra_column, ranges, library)
    n = target.size
    path: list = []
    plain = tuple(n for n in library if not get_term(n).shape and n not in PAIR)
    _, _, residual = scorer.fit(plain, {})
    tau = autocorrelation_time(residual)
    m = 0
    if stick_rows is not None and extra_column is None:
        build_stick, stick_target = stick_rows
        stick_target = np.asarray(stick_target, float)
        m = stick_target.size
        if m >= MIN_STICK_ROWS:
            basis = _orthonormal(build_stick(plain, {}))
            rest = stick_target - basis @ (basis.T @ stick_target)
            dof = m - basis.shape[1]
            sigma_b = np.sqrt(float(rest @ rest) / max(dof, 1))
            sigma = np.sqrt(float(residual @ residual) / n)
            m = m if dof >= MIN_STICK_ROWS // 2 and sigma_b > 0 and sigma > 0 else 0
        else:
            m = 0
        if m:
            weight = np.sqrt(tau) * sigma / sigma_b

            def stacked(names, shape, build=build_design):
                return np.vstack([build(names, shape), weight * build_stick(names, shape)])

            target = np.concatenate([target, weight * stick_target])
            scorer = _Scorer(stacked, target, None, ranges, library)
            scorer.open_below = {"v_s"}
            n = n + tau * m
            path.append(f"stick rows = {m}, sigma_b = {sigma_b:.3g}")
    n_eff = max(n / tau, 2.0 * len(library))
    path.append(f"tau = {tau:.2f}")
    chosen, shape, best, bic = _stepwise(scorer, library, n, n_eff, (), {}, path)
    scores = []
    for move in _removals(chosen):
        names = tuple(x for x in chosen if x not in move)
        r, _, _ = scorer.fit(names, shape)
        scores.append(CandidateScore("+".join(move), True, float(bic(r, names) - best)))
    for move in _moves(chosen, library):
        names = _ordered((*chosen, *move), library)
        new = [s for s in shape_names(names) if s not in shape]
        r, _, _ = scorer.fit(names, shape, search=new, base=chosen)
        scores.append(CandidateScore("+".join(move), False, float(bic(r, names) - best)))
    return Selection(
        chosen, dict(shape), float(best), float(n_eff), tau, tuple(scores), tuple(path), library
    )
