"""Counters of one search: what it did, typed, for ``--json``, the bench and the tests."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class BnbStats:
    """What the branch and bound did (`localizer.search.bnb.branch_and_bound`).

    Attributes
    ----------
    headings : T, headings over 360°.
    roots, searched_roots : roots of the tree, and root searches run over all rounds.
    rounds, sub_rounds : threshold rounds in all, and in the sub-search (an eighth of the points).
    sub_lookups : lookups of the sub-search.
    exact_hypotheses : how many of the runners-up are exact.
    exact_below : every distinct pose with J below this was searched exactly.
    incumbent : the full J of the sub-search's best pose (bounds J* above).
    nodes, leaves : nodes bounded and leaves scored.
    best_cost : J of the best leaf at the search points.
    nodes_per_level : nodes bounded at each translation level k = 0..depth.
    """

    headings: int
    roots: int
    searched_roots: int
    rounds: int
    sub_rounds: int
    sub_lookups: int
    exact_hypotheses: int
    exact_below: float
    incumbent: float
    nodes: int
    leaves: int
    best_cost: float
    nodes_per_level: tuple[int, ...] = ()

    @property
    def heading_step(self) -> float:
        """The heading step [rad]."""
        return 2.0 * math.pi / self.headings


@dataclass(frozen=True)
class SearchStats:
    """Counters of one search: J evaluations, EDT lookups and, for bnb, its tree.

    ``evaluations`` counts poses scored (coarse grid and refinement) or nodes bounded
    plus leaves scored; ``lookups`` counts distance-field reads (pooled or sampled).
    """

    evaluations: int
    lookups: int
    bnb: BnbStats | None = None

    def to_dict(self) -> dict[str, float | int | list[int] | None]:
        """Flat, as ``--json`` prints them under ``"stats"`` (an infinite bound is null)."""
        out: dict[str, float | int | list[int] | None] = {"evaluations": self.evaluations, "lookups": self.lookups}
        if self.bnb is not None:
            for name, value in vars(self.bnb).items():
                if isinstance(value, tuple):
                    out[name] = list(value)
                elif isinstance(value, float) and not math.isfinite(value):
                    out[name] = None
                else:
                    out[name] = value
        return out
