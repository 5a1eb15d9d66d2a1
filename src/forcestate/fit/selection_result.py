"""Results of the term selection: every candidate's score, and the chosen set."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcestate.fit.relevance import DEFAULT_MIN_EFFECT, Evidence

PAIR_ALTERNATIVE = ("preload", "f_f")  # the asymmetric friction pair's equivalent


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
    evidence : Evidence or None
        The relevance tests on the chosen set (with the candidate added when it
        is excluded); for a degenerate candidate (its shape value at an end of its
        range) taken at that value.
    """

    name: str
    included: bool
    delta_bic: float
    evidence: Evidence | None = None

    def to_dict(self) -> dict:
        finite = bool(np.isfinite(self.delta_bic))
        out = {
            "included": self.included,
            "delta_bic": self.delta_bic if finite else None,
            "degenerate": not finite,
        }
        if self.evidence is not None:
            out.update(self.evidence.to_dict())
        out["relevant"] = bool(out.get("relevant", False) and not out["degenerate"])
        return out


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
    min_effect : float
        Floor of a term's unique force, fraction of the RMS transmitted force.
    notes : tuple of str
        Candidates left out of the library and why.
    """

    terms: tuple[str, ...]
    shape: dict[str, float]
    bic: float
    n_effective: float
    autocorrelation_time: float
    scores: tuple[CandidateScore, ...]
    path: tuple[str, ...]
    library: tuple[str, ...]
    min_effect: float = DEFAULT_MIN_EFFECT
    notes: tuple[str, ...] = ()

    def to_dict(self) -> dict:
        return {
            "criterion": (
                "relevance: 95 % interval excludes zero; unique force >= "
                f"{self.min_effect:g} of RMS F_T and >= 2 x the mass-uncertainty force; "
                "block cross-validation; both halves (search: BIC, n_eff = n / tau)"
            ),
            "chosen": list(self.terms),
            "shape": dict(self.shape),
            "bic": self.bic,
            "n_effective": self.n_effective,
            "autocorrelation_time_samples": self.autocorrelation_time,
            "min_effect": self.min_effect,
            "scores": {s.name: s.to_dict() for s in self.scores},
            "path": list(self.path),
            "library": list(self.library),
            "notes": list(self.notes),
        }

    def summary(self) -> str:
        lines = [
            f"term selection (relevance rule; BIC search, n_eff = {self.n_effective:.0f}, "
            f"tau = {self.autocorrelation_time:.1f} samples): {', '.join(self.terms)}",
            f"  {'candidate':<16} {'in':>3} {'dBIC':>11} {'unique F':>9} {'mass err':>9} "
            f"{'CV gain':>9} {'halves':>6}  failed",
        ]
        for s in sorted(self.scores, key=lambda s: (not s.included, -s.delta_bic)):
            e = s.evidence
            if e is None:
                cells = f"{'-':>9} {'-':>9} {'-':>9} {'-':>6}  degenerate"
            else:
                mass = "-" if e.mass_effect is None else f"{100 * e.mass_effect:8.3g}%"
                halves = "".join("y" if h else "n" for h in e.halves)
                failed = (*e.failed, *(() if np.isfinite(s.delta_bic) else ("degenerate",)))
                cells = (
                    f"{100 * e.effect:8.3g}% {mass:>9} {e.cv_gain:9.3g} {halves:>6}  "
                    f"{','.join(failed)}"
                )
            lines.append(
                f"  {s.name:<16} {'yes' if s.included else '':>3} {s.delta_bic:11.4g} {cells}"
            )
        lines += [f"  note: {note}" for note in self.notes]
        if set(PAIR_ALTERNATIVE) <= set(self.terms):
            lines.append(
                "  note: preload + f_f equals asymmetric friction "
                "f_f_pos = C + F_F, f_f_neg = F_F - C"
            )
        return "\n".join(lines)
