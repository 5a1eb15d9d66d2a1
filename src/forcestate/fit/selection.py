"""Automatic term selection: a stepwise BIC search, then the relevance rule.

The rule (what is selected)
---------------------------
The chosen set is the one in which every term passes the four tests of
:mod:`forcestate.fit.relevance` and no excluded candidate does when added:
its 95 % batch-means interval excludes zero; its unique force (the RMS force the
fit loses without it) is at least 0.2 % of the RMS transmitted force and at least
twice what the stated mass uncertainty (+-2 %) can put in the same direction;
contiguous-block cross-validation prefers the model with it; and the first two
hold again when the model is refitted on each half of the record.  Memory terms
(kappa, p) are never candidates on a single record: at one test frequency a
first-order memory state imitates a spring and a damper together; they are
considered only by the joint fit of several records at different test
frequencies (:mod:`forcestate.fit.joint`).

Search
------
The BIC stage proposes a set: for k fitted quantities (coefficients, searched shape
parameters (a shape value given is held and not counted), and the mass when it is
fitted) and residual sum of squares RSS over n samples,
BIC = n_eff log(RSS / n) + k log(n_eff), n_eff = n / tau, with tau the integrated
autocorrelation time of the residual of the plain library (Geyer's initial positive
sequence).  Forward: add the candidate that lowers the BIC most,
while any does.  Backward: remove the term whose removal lowers it most, while
any does.  Exchange: when neither changes the set, try every one-for-one swap;
the three alternate until none changes the set.  A candidate with a new shape
parameter is scored with that parameter at its best start-grid value (the other
shape values held); a move that adds a shape parameter is refined by Brent when it
is accepted, and the proposal's shape values once more at the end.  The rule stage
then alternates a prune (remove the failing term with the smallest margin, refit
the shapes) and a grow (add the passing candidate with the largest unique force; a
candidate with a new shape parameter that passes on the grid is refined and tested
again) until the set holds; the BIC alone never admits a term.

Cost
----
Every fit is a small solve on per-block sufficient statistics of the library
(:mod:`forcestate.fit.blockstats`): the shape-free columns, the target, the extra
column and the mass-error force are summed per block in one pass; a column at a
new shape value costs one pass (block by block with ``pointwise``, where a candidate's
start-grid columns share one pass) and its products are cached.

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
Stribeck region all below the fitted samples) is no longer a degenerate f_s.  With
the mass fitted the breakaway rows carry their x'' (about 0) in the mass column.
The caller finds the sticks with :func:`forcestate.fit.linear.breakaway_samples` at
the velocity scale :func:`stick_velocity_scale` (sigma_v, at least 1e-3 of the peak
|x'|: a noise-free record's sigma_v is a rounding error).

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
from functools import partial

import numpy as np

from forcestate.errors import InputError
from forcestate.fit.relevance import (
    DEFAULT_MIN_EFFECT,
    Rows,
    evidence_from_stats,
    halves_of,
)
from forcestate.fit.scorer import MASS, TARGET, _Scorer, autocorrelation_time
from forcestate.fit.selection_result import PAIR_ALTERNATIVE, CandidateScore, Selection
from forcestate.fit.separable import ShapeRange
from forcestate.fit.sticks import (
    STICK_RESOLUTION,
    fitted_rows,
    plain_residual,
    stick_velocity_scale,
    with_stick_rows,
)
from forcestate.terms import Group, get_term, shape_names

__all__ = [
    "DEFAULT_LIBRARY",
    "MEMORY_LIBRARY",
    "STICK_RESOLUTION",
    "CandidateScore",
    "Selection",
    "select_terms",
    "stick_velocity_scale",
]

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
    "f_f_pos",
    "f_f_neg",
)
MEMORY_LIBRARY = ("kappa",)
PAIR = ("f_f_pos", "f_f_neg")
STRIBECK = "f_s"
SIMPLER = {"k_db": "k1", "b_db": "b1"}  # x_db -> 0 turns the first into the second
MAX_STEPS = 40


def _count(names, has_extra, held=()) -> int:
    """Fitted quantities of a set: its coefficients, its shape parameters that are searched
    (not those ``held`` at given values) and the mass when it is fitted."""
    return len(names) + sum(s not in held for s in shape_names(names)) + int(has_extra)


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


def _bic_of(scorer, n, n_eff):
    """``bic(rss, names)``: n_eff log(RSS / n) + k log(n_eff), k of :func:`_count` (the mass
    counted with the scorer's extra column, its held shape values not); inf for RSS not finite."""
    has_extra = scorer.extra is not None
    held = tuple(scorer.held)

    def bic(rss, names):
        if not np.isfinite(rss):
            return float("inf")
        k = _count(names, has_extra, held)
        return n_eff * np.log(max(rss, 1e-300) / n) + k * np.log(n_eff)

    return bic


def _additions(scorer, library, bic, current, shape):
    """Forward trials ``(bic, size, label, names, shape)``, a new shape value on the grid."""
    trials = []
    for move in _moves(current, library):
        names = _ordered((*current, *move), library)
        new = [s for s in shape_names(names) if s not in shape]
        r, sh, _ = scorer.fit(names, shape, search=new, refine=False)
        trials.append((bic(r, names), len(move), "+" + "+".join(move), names, sh))
    return trials


def _deletions(scorer, library, bic, current, shape):
    """Backward trials ``(bic, 0, label, names, shape)``: every removal, and the friction pair
    replaced by preload or by f_f alone (the pair may be one friction term too many)."""
    trials = []
    for move in _removals(current):
        names = tuple(n for n in current if n not in move)
        r, sh, _ = scorer.fit(names, shape, refine=False)
        trials.append((bic(r, names), 0, "-" + "+".join(move), names, sh))
    if all(n in current for n in PAIR):
        rest = tuple(n for n in current if n not in PAIR)
        for alternative in PAIR_ALTERNATIVE:
            if alternative in library and _has_level((*rest, alternative)) >= (STRIBECK in rest):
                names = _ordered((*rest, alternative), library)
                r, sh, _ = scorer.fit(names, shape, refine=False)
                label = f"-{'+'.join(PAIR)}+{alternative}"
                trials.append((bic(r, names), 0, label, names, sh))
    return trials


def _swaps(scorer, library, bic, current, shape):
    """Exchange trials ``(bic, 0, label, names, shape)``: one term (or the pair) out, another
    in, a new shape value on the grid."""
    trials = []
    for out_move in _removals(current):
        rest = tuple(n for n in current if n not in out_move)
        for in_move in _moves(rest, library):
            if set(in_move) & set(out_move):
                continue
            names = _ordered((*rest, *in_move), library)
            new = [x for x in shape_names(names) if x not in shape_names(rest)]
            r, sh, _ = scorer.fit(names, shape, search=new, refine=False)
            label = f"~{'+'.join(out_move)}>{'+'.join(in_move)}"
            trials.append((bic(r, names), 0, label, names, sh))
    return trials


def _descend(scorer, bic, trials_of, state, path, *, refine, repeat=True):
    """Move ``state`` (names, shape, bic) to the lowest-BIC trial of ``trials_of(names, shape)``
    (the smaller move on a tie) while that lowers the BIC, once unless ``repeat``; ``refine``:
    a new shape value refined by Brent (the grid's kept if that fails).  -> (state, moved)."""
    moved = False
    while trials := trials_of(*state[:2]):
        score, _, label, names, trial_shape = min(trials, key=lambda t: (t[0], t[1]))
        if score >= state[2]:
            break
        if refine:
            new = [s for s in shape_names(names) if s not in state[1]]
            rss, refined, _ = scorer.fit(names, trial_shape, search=new)
            if np.isfinite(rss):
                trial_shape, score = refined, bic(rss, names)
        state, moved = (names, trial_shape, score), True
        path.append(label)
        if not repeat:
            break
    return state, moved


def _stepwise(scorer, library, n, n_eff, start, shape, path):
    """The BIC stage from the set ``start`` (module docstring): forward, backward and, when
    neither moves, exchange steps until none does; then the proposal's shape values refined.
    Returns (names, shape, BIC, ``bic(rss, names)``); the moves go to ``path``."""
    bic = _bic_of(scorer, n, n_eff)
    forward, backward, exchange = (
        partial(trials, scorer, library, bic) for trials in (_additions, _deletions, _swaps)
    )
    current = _ordered(start, library)
    rss, shape, _ = scorer.fit(current, shape, search=shape_names(current))
    state = (current, shape, bic(rss, current))
    for _ in range(MAX_STEPS):
        state, added = _descend(scorer, bic, forward, state, path, refine=True)
        state, removed = _descend(scorer, bic, backward, state, path, refine=False)
        if not (added or removed):
            state, swapped = _descend(scorer, bic, exchange, state, path, refine=True, repeat=False)
            if not swapped:
                break
    current, shape, best = state
    rss, refined, _ = scorer.fit(current, shape, search=shape_names(current))  # refined
    if np.isfinite(rss):
        shape, best = refined, bic(rss, current)
    return current, shape, best, bic


def _tester(scorer, rows):
    """``test(names, shape, move) -> Evidence`` from the scorer's per-block statistics."""

    cache = {}

    def rest_of(rest_names, shape):
        """The shape of the set without the move, re-optimised (None: none to move)."""
        needed = shape_names(rest_names)
        key = (rest_names, tuple(sorted((k, shape[k]) for k in needed if k in shape)))
        if needed and key not in cache:
            if len(cache) > 256:
                cache.clear()
            rss, rest_shape, _ = scorer.fit(rest_names, shape, search=needed)
            cache[key] = rest_shape if np.isfinite(rss) else None
        return cache.get(key)

    def test(names, shape, move):
        keys = scorer.keys(names, shape)
        index = [names.index(m) for m in move]
        rest_names = tuple(n for n in names if n not in move)
        rest_shape = rest_of(rest_names, shape)
        if rest_shape is None:
            rest_keys = [k for j, k in enumerate(keys) if j not in index]
        else:
            rest_keys = scorer.keys(rest_names, rest_shape)
        mass = MASS if rows.mass_force is not None else None
        return evidence_from_stats(scorer.stats, keys, rest_keys, index, TARGET, rows, mass)

    return test


def _pair_step(chosen, shape, library, test):
    """The friction pair as preload + f_f: keep only the parts that pass (or None)."""
    if not all(n in chosen for n in PAIR) or not all(n in library for n in PAIR_ALTERNATIVE):
        return None
    rest = tuple(n for n in chosen if n not in PAIR)
    both = _ordered((*rest, *PAIR_ALTERNATIVE), library)
    verdict = {n: test(both, shape, (n,)) for n in PAIR_ALTERNATIVE}
    failing = [n for n in PAIR_ALTERNATIVE if not verdict[n].relevant]
    if not failing:
        return None
    keep = [n for n in PAIR_ALTERNATIVE if n not in failing]
    if not keep:  # both fail: keep the stronger; the prune judges it next
        keep = [max(PAIR_ALTERNATIVE, key=lambda n: verdict[n].effect)]
    return _ordered((*rest, *keep), library), f"-{'+'.join(PAIR)}+{'+'.join(keep)}"


def _simpler_step(chosen, shape, library, test):
    """A deadband term that adds nothing to its plain counterpart becomes that term."""
    for term, plain in SIMPLER.items():
        if term in chosen and plain not in chosen and plain in library:
            both = _ordered((*chosen, plain), library)
            if not test(both, shape, (term,)).relevant:
                names = _ordered((*(n for n in chosen if n != term), plain), library)
                return names, f"~{term}>{plain}"
    return None


def _prune(scorer, library, chosen, shape, test, min_effect, path):
    """Remove failing terms (a pair moved together, a simpler equivalent first) until all pass."""
    while chosen:
        # a pair moved together first, then a simpler equivalent (tuples are truthy)
        swap = _pair_step(chosen, shape, library, test) or _simpler_step(
            chosen, shape, library, test
        )
        if swap is not None:
            chosen = swap[0]
            _, shape, _ = scorer.fit(chosen, shape, search=shape_names(chosen))
            path.append(swap[1])
            continue
        verdict = {move: test(chosen, shape, move) for move in _removals(chosen)}
        failing = [m for m, e in verdict.items() if not e.relevant]
        if not failing:
            break
        worst = min(failing, key=lambda m: verdict[m].margin(min_effect))
        chosen = tuple(n for n in chosen if n not in worst)
        _, shape, _ = scorer.fit(chosen, shape, search=shape_names(chosen))
        path.append(f"-{'+'.join(worst)} ({','.join(verdict[worst].failed)})")
    return chosen, shape


def _passing(scorer, library, chosen, shape, test, seen):
    """The candidates not in ``seen`` that pass when added: (effect, move, names, shape)."""
    trials = []
    for move in _moves(chosen, library):
        names = _ordered((*chosen, *move), library)
        if names in seen:
            continue
        new = [s for s in shape_names(names) if s not in shape]
        # a new shape value is first taken on the start grid (no pass over the rows);
        # a candidate that passes there is refined and tested again
        rss, trial_shape, _ = scorer.fit(names, shape, search=new, refine=False)
        if not np.isfinite(rss):
            continue
        verdict = test(names, trial_shape, move)
        if verdict.relevant and new:
            rss, trial_shape, _ = scorer.fit(names, trial_shape, search=new)
            if not np.isfinite(rss):
                continue
            verdict = test(names, trial_shape, move)
        if verdict.relevant:
            trials.append((verdict.effect, move, names, trial_shape))
    return trials


def _apply_rule(scorer, library, chosen, shape, test, min_effect, path):
    """Prune failing terms and grow passing candidates until the set holds."""
    seen = {chosen}
    for _ in range(MAX_STEPS):
        chosen, shape = _prune(scorer, library, chosen, shape, test, min_effect, path)
        trials = _passing(scorer, library, chosen, shape, test, seen)
        if not trials:
            break
        _, move, chosen, shape = max(trials, key=lambda t: t[0])
        seen.add(chosen)
        _, shape, _ = scorer.fit(chosen, shape, search=shape_names(chosen))
        path.append(f"+{'+'.join(move)} (relevant)")
    return chosen, shape


def _checked_library(library, allow_memory):
    library = tuple(library)
    memory = tuple(n for n in library if get_term(n).group == Group.MEMORY)
    if memory and not allow_memory:
        raise InputError(
            f"memory term(s) {', '.join(memory)} are not chosen from a single record (at one "
            "test frequency a memory state imitates a spring and a damper); give several "
            "records at different frequencies, or name the terms"
        )
    return library


def select_terms(
    build_design: Callable[[tuple, Mapping], np.ndarray],
    target: np.ndarray,
    ranges: Mapping,
    *,
    library=DEFAULT_LIBRARY,
    extra_column: np.ndarray | None = None,
    stick_rows: tuple | None = None,
    row_index: np.ndarray | None = None,
    row_group: np.ndarray | None = None,
    mass_force: np.ndarray | None = None,
    min_effect: float = DEFAULT_MIN_EFFECT,
    allow_memory: bool = False,
    pointwise: bool = False,
    shape: Mapping[str, float] | None = None,
) -> Selection:
    """Choose the terms of a force-state model (the rule of the module docstring).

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
        Candidate terms (memory terms only with ``allow_memory``).
    extra_column : ndarray, shape (n_used,), optional
        A column always in the model (the acceleration, when the mass is fitted).
    stick_rows : (callable, ndarray[, ndarray[, ndarray]]), optional
        ``(build_stick(names, shape) -> ndarray (m, len(names)), stick_target,
        stick_index, stick_extra)``: the breakaway rows of :func:`breakaway_samples`
        (the design at the static level, x' -> 0 in the direction of the slip), their
        sample positions, and ``extra_column`` on them (needed, and used, only with
        ``extra_column``).  They join the fitted samples with weight sqrt(tau) sigma /
        sigma_b (sigma_b their residual scatter on the whole plain library), each
        counting as one independent observation.
    row_index : ndarray of int, shape (n_used,), optional
        Sample position of each fitted row (default: consecutive); orders the rows
        for the batches, the folds and the halves.
    row_group : ndarray of int, shape (n_used,), optional
        Record of each row in a joint fit (the halves are taken per record).
    mass_force : ndarray, shape (n_used,), optional
        dM x'' [N]: the force of the stated mass uncertainty on the fitted rows
        (None with the mass fitted, or to skip that test).
    min_effect : float
        Floor of a term's unique force, fraction of the RMS transmitted force.
    allow_memory : bool
        Let memory terms be candidates (the joint fit of several records).
    pointwise : bool
        ``build_design(names, shape, rows=...)`` also accepts ``rows`` (a slice or an
        index array of the fitted rows) and returns those rows only (every column at
        a row depends on that row alone): a column at a new shape value is then built
        block by block into reused buffers, without fresh full-length arrays.
    shape : mapping of str to float, optional
        Shape values given [SI]: held at these values, never searched (``ranges``
        need not hold them; ``build_design`` builds their columns with them).

    Returns
    -------
    Selection
    """
    library = _checked_library(library, allow_memory)
    target = np.asarray(target, float)
    ranges = {  # a coarser start grid keeps the many candidate searches affordable
        k: ShapeRange(v.lower, v.upper, v.grid[::2], v.log_scale) for k, v in ranges.items()
    }
    plain = tuple(n for n in library if not get_term(n).shape and n not in PAIR)
    every_plain = tuple(n for n in library if not get_term(n).shape)
    fitted = fitted_rows(
        build_design, target, every_plain, extra_column, row_index, row_group, mass_force
    )
    in_plain = [every_plain.index(name) for name in plain]
    residual = plain_residual(fitted.plain_columns, in_plain, target, extra_column)
    tau = autocorrelation_time(residual)
    path: list = []
    rows = with_stick_rows(fitted, stick_rows, tau, residual, plain, every_plain, path)
    scorer, test_rows = _scorer_of(rows, ranges, library, min_effect, pointwise, shape)
    return search_terms(
        scorer, library, rows.n_bic, tau, test_rows, path, allow_memory=allow_memory
    )


def _scorer_of(rows, ranges, library, min_effect, pointwise, shape):
    """The scorer of the rows (in record order) and the :class:`Rows` of their tests."""
    order = np.lexsort((rows.positions, rows.groups))
    half = halves_of(rows.positions, rows.groups)[order]
    scorer = _Scorer(
        rows.build,
        rows.target,
        rows.extra_column,
        ranges,
        library,
        order=order,
        half=half,
        mass_force=rows.mass_force,
        plain=rows.plain_columns,
        pointwise=pointwise,
    )
    if rows.n_stick:
        scorer.open_below = {"v_s"}
    scorer.held = {k: float(v) for k, v in (shape or {}).items()}
    mass = None if rows.mass_force is None else np.asarray(rows.mass_force, float)[order]
    return scorer, Rows(half, mass, min_effect, rows.extra_column is not None)


def search_terms(scorer, library, n, tau, rows, path, *, allow_memory=False) -> Selection:
    """The search and the rule on a scorer's statistics (the rows are no longer needed).

    The one search of the in-memory selection (:func:`select_terms`) and of the streamed
    one (:func:`forcestate.fit.selection_stats.select_from_chunks`).

    Parameters
    ----------
    scorer : _Scorer
        The per-block statistics of the candidate library.
    library : tuple of str
        Candidate terms (checked).
    n : float
        Rows of the BIC (fitted rows plus tau per breakaway row).
    tau : float
        Autocorrelation time of the plain library's residual [samples].
    rows : Rows
        The floor, the mass test (``rows.mass_force`` not None) and the extra column.
    path : list of str
        The search path so far (appended to).
    allow_memory : bool
        Memory terms were candidates.
    """
    min_effect = rows.min_effect
    n_eff = max(n / tau, 2.0 * len(library))
    path.append(f"tau = {tau:.2f}")
    chosen, shape, best, bic = _stepwise(scorer, library, n, n_eff, (), {}, path)
    path.append("rule:")
    test = _tester(scorer, rows)
    chosen, shape = _apply_rule(scorer, library, chosen, shape, test, min_effect, path)
    rss, shape, _ = scorer.fit(chosen, shape)
    best = bic(rss, chosen)
    scores = []
    for move in _removals(chosen):
        names = tuple(x for x in chosen if x not in move)
        r, _, _ = scorer.fit(names, shape)
        verdict = test(chosen, shape, move)
        scores.append(CandidateScore("+".join(move), True, float(bic(r, names) - best), verdict))
    for move in _moves(chosen, library):
        names = _ordered((*chosen, *move), library)
        new = [s for s in shape_names(names) if s not in shape]
        r, trial_shape, _ = scorer.fit(names, shape, search=new, refine=False)
        verdict = test(names, trial_shape, move)  # at the grid end when degenerate
        scores.append(CandidateScore("+".join(move), False, float(bic(r, names) - best), verdict))
    notes = []
    if not allow_memory:
        notes.append(
            "memory terms (kappa, p) are chosen only from several records at different "
            "test frequencies"
        )
    return Selection(
        chosen,
        dict(shape),
        float(best),
        float(n_eff),
        tau,
        tuple(scores),
        tuple(path),
        library,
        float(min_effect),
        tuple(notes),
    )
