"""The library's verdicts, in words a user understands: on the result, on each candidate,
and on every scan point drawn at the selected candidate.

Pure functions, no viser. The verdicts themselves are the library's
(`localizer.verdicts`, `localizer.stack`, the ray model's beam classes of
`localizer.rank`); this module only words and colours them:

- the result: the robot moved while stacked scans were taken (naming the scans by their
  number in the file, 1-based as the scan range inputs and the CLI's ``--span``), the scan
  does not fit this map, the answer is ambiguous, or one clear answer. Each is said once,
  in plain words (`Verdict.lines`); the library's own sentences, with their figures, are
  kept for a closed fold (`Verdict.reasons`);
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
from localizer.profile import MapProfile
from localizer.rank import BEAM_FREE, BEAM_INLIER, BEAM_THROUGH, BEAM_UNKNOWN
from localizer.verdicts import fit_code

#: Scan point colours by fit (Okabe-Ito's colour-blind-safe set; the candidates use another
#: set, `app.scene.probability_colour`): on a wall (the scan colour), through a wall, unexplained.
#: Blue, vermillion and near-black differ in lightness and hue for every common colour vision.
INLIER_RGB = (0, 114, 178)
THROUGH_RGB = (213, 94, 0)
UNEXPLAINED_RGB = (40, 40, 40)
#: The table's word for each of the library's consistency reason codes, worst first.
GOOD_FIT = "✓ good"
#: The table's **fit** word for each of `localizer.verdicts.fit_code`'s answers.
FIT_WORDS = {"sees_through_walls": "✗ walls", "few_inliers": "✗ poor", "loose_fit": "~ loose", "": GOOD_FIT}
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
    moved_scans : the scans that disagree with the first one used, by file index (0-based).
    first_scan : file index (0-based) of the first scan used.
    consistency_codes, ambiguity_codes : the library's reason codes, for the plain words.
    inliers, through, misfit : the share of the best pose's points on a wall, of its beams
        through walls, and its misfit, as the verdict read them (on a calibrated map without
        the walls its own scans see through: `MapProfile.fit`); NaN when not known.
    spread_m, spread_deg : how far the farthest of them sits from the first [m, °].
    drive : the drive the scans were taken on, in words ("" for a robot standing still).
    profile : the map's calibration profile the verdicts used (``None``: the global defaults);
        the table's **fit** words use it too, as the CLI's do.
    calibration : the map's calibration state in one line (`localizer.calibrate_io.Calibration.line`).
    """

    ambiguity: tuple[str, ...] = ()
    consistency: tuple[str, ...] = ()
    moved_scans: tuple[int, ...] = ()
    first_scan: int = 0
    spread_m: float = 0.0
    spread_deg: float = 0.0
    drive: str = ""
    consistency_codes: tuple[str, ...] = ()
    ambiguity_codes: tuple[str, ...] = ()
    inliers: float = math.nan
    through: float = math.nan
    profile: MapProfile | None = None
    calibration: str = ""
    misfit: float = math.nan

    @classmethod
    def of(cls, hyps: Hypotheses, first_scan: int = 0) -> Verdict:
        """The verdict of ``hyps``, a search over the scans from index ``first_scan`` on."""
        ambiguity = tuple(r.text for r in hyps.ambiguity_reasons)
        if hyps.ambiguous and not ambiguity:
            ambiguity = (hyps.ambiguity_note,) if hyps.ambiguity_note else ("several poses fit",)
        stack = hyps.stack
        moved = tuple(first_scan + k for k in stack.moved_scans) if hyps.moved and stack is not None else ()
        profile = hyps.calibration.profile if hyps.calibration is not None else None
        # the measures as the verdict read them (a drive's: its last scan's): on a calibrated map,
        # its own scans' glass not counted
        fitted = hyps.verdict_fit if hyps.candidates else None
        misfit, through, inliers = (math.nan, math.nan, math.nan) if fitted is None else profile.fit(fitted) \
            if profile is not None else (fitted.misfit, fitted.see_through, fitted.inlier_fraction)
        return cls(
            ambiguity=ambiguity,
            consistency=tuple(r.text for r in hyps.consistency_reasons) if not hyps.consistent else (),
            consistency_codes=tuple(r.code for r in hyps.consistency_reasons) if not hyps.consistent else (),
            ambiguity_codes=tuple(r.code for r in hyps.ambiguity_reasons),
            inliers=inliers,
            through=through,
            misfit=misfit,
            moved_scans=moved,
            first_scan=first_scan,
            spread_m=stack.spread_m if stack is not None and moved else 0.0,
            spread_deg=math.degrees(stack.spread_yaw) if stack is not None and moved else 0.0,
            drive=hyps.motion.note if hyps.motion is not None else "",
            profile=profile,
            calibration=hyps.calibration.line() if hyps.calibration is not None else "",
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
        """The verdict as short markdown lines in plain words, worst first (one green line when trusted)."""
        out = []
        if self.moved:
            which = ", ".join(str(k + 1) for k in self.moved_scans)
            plural = "s" if len(self.moved_scans) > 1 else ""
            out.append(
                f"**⚠ The robot moved** while these scans were taken: scan{plural} {which} "
                f"{'sit' if plural else 'sits'} up to {self.spread_m:.2f} m and {self.spread_deg:.1f}° "
                f"from scan {self.first_scan + 1}. The candidates use only the scans that agree with it."
            )
        if self.consistency:
            out.append(f"**⚠ Does this scan belong to this map?** At the best pose {self._misfit()}: "
                       "check the map and the lidar mount.")
        if self.ambiguity:
            out.append(f"**⚠ Ambiguous:** {self._ambiguity()}")
        if not out:
            own = ", and the scan fits as this map's own scans do" if self.profile is not None else ""
            out.append(f"**✓ One clear answer:** no other place fits nearly as well{own}.")
        if self.drive:
            out.append(f"**Drive:** {_sentence(self.drive)} The poses are where the robot is at the last scan.")
        return out

    def reasons(self) -> list[str]:
        """The library's own sentences behind the verdict, with their figures (for a closed fold)."""
        return [_sentence(t) for t in self.consistency + self.ambiguity]

    def _misfit(self) -> str:
        """What is wrong with the best pose's fit, in words: against this map's own scans when it
        is calibrated (`MapProfile`), else by the library's codes.
        """
        if self.profile is not None:
            own = self._against_own_scans(self.profile)
            if own:
                return own
        parts = []
        if "few_inliers" in self.consistency_codes:
            share = f"only {self.inliers:.0%}" if math.isfinite(self.inliers) else "few"
            parts.append(f"{share} of its points lie on a wall")
        if "loose_fit" in self.consistency_codes:
            parts.append("its points lie near walls, not on them")
        if "sees_through_walls" in self.consistency_codes:
            share = f"{self.through:.0%}" if math.isfinite(self.through) else "many"
            parts.append(f"{share} of its beams pass through walls")
        return " and ".join(parts) or "the scan does not fit the map well"

    def _against_own_scans(self, profile: MapProfile) -> str:
        """'it fits worse than 99% of this map's own scans (misfit 0.54, ...)', from the profile's
        measures that the best pose is worse on (`MapProfile.score`); "" when none is.
        """
        values = {"misfit": self.misfit, "see_through": self.through, "inliers": self.inliers}
        shown = {"misfit": f"misfit {self.misfit:.2f}", "see_through": f"{self.through:.0%} of its beams "
                 "through walls", "inliers": f"{self.inliers:.0%} of its points on a wall"}
        parts = profile.score(self.misfit, self.through, self.inliers)
        worse: dict[str, float] = {}
        for name, excess in parts.items():
            if excess > 0 and math.isfinite(values[name]):
                worse[name] = profile.worse_share(name, values[name])
        if not worse:
            return ""
        named = ", ".join(shown[n] for n in sorted(worse, key=lambda n: -parts[n]))
        return f"it fits worse than {max(worse.values()):.0%} of this map's own scans ({named})"

    def _ambiguity(self) -> str:
        """Why another pose may be the right one, in words (the library's codes)."""
        words = {
            "runner_up": "Another place fits about as well as #1: compare the candidates before you choose.",
            "no_covariance": "The best pose is not pinned down in some direction, as in a long corridor.",
            "poorly_constrained": "The best pose is only loosely pinned down, as in a corridor.",
            "flat": "Many places fit about equally: the right one may not be among the candidates.",
            "low_probability": "The calibrated probability of the best pose is low: compare the "
                               "candidates before you choose.",
        }
        codes = dict.fromkeys(self.ambiguity_codes)
        if "flat" in codes:  # many places fit: that another does goes without saying
            codes.pop("runner_up", None)
        said = [words[c] for c in codes if c in words]
        if not said:  # reasons the page has no words for: the library's own
            said = [_sentence(t) for t in self.ambiguity]
        return " ".join(said)  # each a sentence of its own, capitalised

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


def fit_word(candidate: Candidate, rule: HypothesisConfig, profile: MapProfile | None = None) -> str:
    """The table's **fit** word for ``candidate``: the library's consistency rule, applied to it.

    ``profile``: the map's own yardstick when it is calibrated (`Verdict.profile`), so that
    the word agrees with the verdict and with the CLI's table.
    """
    code = fit_code(candidate, rule, profile)
    return "-" if code is None else FIT_WORDS[code]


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
