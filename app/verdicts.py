"""The library's verdicts, in words a user understands: on the result, on each candidate,
and on every scan point drawn at the selected candidate.

Pure functions, no viser. The verdicts themselves are the library's
(`localizer.verdicts`, `localizer.stack`, the ray model's beam classes of
`localizer.rank`); this module only words and colours them:

- the result: the robot moved while stacked scans were taken (naming the scans by their
  index in the file, as the scan range inputs do), the scan does not fit this map, the
  answer is ambiguous, or one clear answer;
- each candidate (the table's **fit** column): the library's consistency rule applied to
  that candidate, as one word;
- each scan point: fits a wall (an inlier), passes through a wall, or unexplained (its
  end lies far from any wall).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from localizer import Candidate, Hypotheses, HypothesisConfig
from localizer.rank import BEAM_FREE, BEAM_INLIER, BEAM_THROUGH, BEAM_UNKNOWN
from localizer.verdicts import consistency_reasons

#: Scan point colours by fit: on a wall (the scan colour), through a wall, unexplained.
INLIER_RGB = (0, 160, 255)
THROUGH_RGB = (225, 0, 45)
UNEXPLAINED_RGB = (255, 140, 0)
#: The table's word for each of the library's consistency reason codes, worst first.
FIT_WORDS = (("sees_through_walls", "✗ walls"), ("few_inliers", "✗ poor"), ("loose_fit", "~ loose"))
GOOD_FIT = "✓ good"
#: What each word means, said under the table when the table shows it.
FIT_MEANING = {
    GOOD_FIT: "the scan fits the map there",
    "✗ walls": "many beams would pass through walls",
    "✗ poor": "few points lie on a wall",
    "~ loose": "the points lie on walls, loosely",
}


def fit_legend(words: list[str]) -> str:
    """What the **fit** words in ``words`` mean, each once, in table order."""
    seen = [w for w in dict.fromkeys(words) if w in FIT_MEANING]
    return "fit: " + "; ".join(f"{w}: {FIT_MEANING[w]}" for w in seen) + "." if seen else ""


@dataclass(frozen=True)
class Verdict:
    """What a search said about its result, kept while manual poses are added.

    Attributes
    ----------
    ambiguity : why the result is ambiguous (the library's reason texts; empty: it is not).
    consistency : why even the best pose does not explain the scan (empty: it does).
    moved_scans : the scans that disagree with the first one used, by file index.
    first_scan : file index of the first scan used.
    spread_m, spread_deg : how far the farthest of them sits from the first [m, °].
    drive : the drive the scans were taken on, in words ("" for a robot standing still).
    """

    ambiguity: tuple[str, ...] = ()
    consistency: tuple[str, ...] = ()
    moved_scans: tuple[int, ...] = ()
    first_scan: int = 0
    spread_m: float = 0.0
    spread_deg: float = 0.0
    drive: str = ""

    @classmethod
    def of(cls, hyps: Hypotheses, first_scan: int = 0) -> Verdict:
        """The verdict of ``hyps``, a search over the scans from index ``first_scan`` on."""
        ambiguity = tuple(r.text for r in hyps.ambiguity_reasons)
        if hyps.ambiguous and not ambiguity:
            ambiguity = (hyps.ambiguity_note,) if hyps.ambiguity_note else ("several poses fit",)
        stack = hyps.stack
        moved = tuple(first_scan + k for k in stack.moved_scans) if hyps.moved and stack is not None else ()
        return cls(
            ambiguity=ambiguity,
            consistency=tuple(r.text for r in hyps.consistency_reasons) if not hyps.consistent else (),
            moved_scans=moved,
            first_scan=first_scan,
            spread_m=stack.spread_m if stack is not None and moved else 0.0,
            spread_deg=math.degrees(stack.spread_yaw) if stack is not None and moved else 0.0,
            drive=hyps.motion.note if hyps.motion is not None else "",
        )

    @property
    def ambiguous(self) -> bool:
        """Whether another pose may be the right one."""
        return bool(self.ambiguity)

    @property
    def moved(self) -> bool:
        """Whether the stacked scans disagree (the robot moved)."""
        return bool(self.moved_scans)

    @property
    def trusted(self) -> bool:
        """Neither ambiguous, nor off the map, nor from a moving robot."""
        return not (self.ambiguity or self.consistency or self.moved_scans)

    def lines(self) -> list[str]:
        """The verdict as markdown lines, worst first (one green line when trusted)."""
        out = []
        if self.moved:
            which = ", ".join(str(k) for k in self.moved_scans)
            plural = "s" if len(self.moved_scans) > 1 else ""
            out.append(
                f"**⚠ The robot moved** while these scans were taken: scan{plural} {which} "
                f"{'sit' if plural else 'sits'} up to {self.spread_m:.2f} m and {self.spread_deg:.1f}° "
                f"from scan {self.first_scan}, the first one used. The candidates come from the scans "
                f"that agree with scan {self.first_scan}; a stack from a moving robot is not to be trusted."
            )
        if self.consistency:
            out.append("**⚠ Does this scan belong to this map?** " + " ".join(_sentence(t) for t in self.consistency))
        if self.ambiguity:
            out.append("**⚠ Ambiguous:** " + " ".join(_sentence(t) for t in self.ambiguity))
        if not out:
            out.append("**✓ One clear answer:** no other place fits nearly as well.")
        if self.drive:
            out.append(f"**Drive:** {_sentence(self.drive)} The poses are where the robot is now, at the last scan.")
        return out

    def title(self) -> str:
        """A notification title for a result that needs a look ("" when trusted)."""
        if self.moved:
            return "The robot moved"
        if self.consistency:
            return "Not this map?"
        if self.ambiguity:
            return "Ambiguous result"
        return ""


def _sentence(text: str) -> str:
    text = text.strip()
    return (text[0].upper() + text[1:] + ("" if text.endswith((".", "?", "!")) else ".")) if text else ""


def fit_word(candidate: Candidate, rule: HypothesisConfig) -> str:
    """The table's **fit** word for ``candidate``: the library's consistency rule, applied to it."""
    if candidate.beams is None and not math.isfinite(candidate.inlier_rms):
        return "-"
    codes = {r.code for r in consistency_reasons(candidate, rule)}
    return next((word for code, word in FIT_WORDS if code in codes), GOOD_FIT)


def fit_colours(classes: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colour of each scan point by its beam's class (`localizer.rank`)."""
    classes = np.asarray(classes)
    out = np.empty((len(classes), 3), np.uint8)
    out[:] = UNEXPLAINED_RGB
    out[classes == BEAM_INLIER] = INLIER_RGB
    out[classes == BEAM_THROUGH] = THROUGH_RGB
    return out


def beam_counts(classes: np.ndarray) -> tuple[int, int, int, int]:
    """Beams per class ``(inlier, through, free, unknown)``, as `Candidate.beams` holds them."""
    n = np.bincount(np.asarray(classes, dtype=np.int64), minlength=4)
    return (int(n[BEAM_INLIER]), int(n[BEAM_THROUGH]), int(n[BEAM_FREE]), int(n[BEAM_UNKNOWN]))
