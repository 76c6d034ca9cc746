"""What ``globloc`` prints: stdout that survives a closed or full reader, one-line stderr,
and the candidate table with its legend.
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
from typing import TYPE_CHECKING

from .errors import OutputError, one_line

if TYPE_CHECKING:
    from .hypotheses import Candidate, Hypotheses, HypothesisConfig
    from .profile import MapProfile


class _Stdout:
    """Lines for stdout, dropped quietly once its reader has gone (a closed pipe).

    Any other write error (``> /dev/full``: no space left) is an `OutputError`, one line and
    exit 2; stdout is then pointed at /dev/null, so that the interpreter's flush at exit
    adds nothing.
    """

    gone = False

    def print(self, text: str) -> None:
        if self.gone:
            return
        try:
            print(text)
        except BrokenPipeError:
            self.close()
        except OSError as err:
            self._failed(err)

    def flush(self) -> None:
        if not self.gone:
            try:
                sys.stdout.flush()
            except BrokenPipeError:
                self.close()
            except OSError as err:
                self._failed(err)

    def _failed(self, err: OSError) -> None:
        self.close()
        raise OutputError(f"stdout: cannot write the output ({err.strerror or err})") from err

    def settle(self) -> None:
        """Flush what is left, silently (after an error has been reported)."""
        with contextlib.suppress(OSError, ValueError):
            sys.stdout.flush()
            return
        self.close()

    def close(self) -> None:
        """Point fd 1 at /dev/null, so that no later flush (the interpreter's at exit) fails."""
        self.gone = True
        with contextlib.suppress(OSError, ValueError, AttributeError):
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)


_OUT = _Stdout()


def _err(text: str) -> None:
    """One line on stderr; a stderr that is closed or full is no reason to fail."""
    with contextlib.suppress(OSError, ValueError):
        print(text, file=sys.stderr, flush=True)


def _warn(text: str) -> None:
    _err(f"globloc: warning: {one_line(text)}")


#: The table's **fit** word for each of `localizer.verdicts.fit_code`'s answers (the GUI's, in ASCII).
FIT_WORDS = {"sees_through_walls": "walls", "few_inliers": "poor", "loose_fit": "loose", "": "good"}
TABLE_LEGEND = ("inl: share of the scan's points on a wall; σ: 1-sigma, '-' when the pose is not pinned "
                "down (no covariance, not exportable); fit: good, loose (on walls, loosely), poor (few points "
                "on a wall), walls (beams pass through walls)")


def fit_word(candidate: Candidate, rule: HypothesisConfig, profile: MapProfile | None = None) -> str:
    """The table's **fit** for ``candidate`` ("-": not scored); ``profile``: the map's own, when calibrated."""
    from .verdicts import fit_code

    code = fit_code(candidate, rule, profile)
    return "-" if code is None else FIT_WORDS[code]


def _print_human(hyps: Hypotheses, rule: HypothesisConfig, first_number: int = 1) -> None:
    """The table, its legend and the verdicts; ``first_number``: the file's number of the first scan used."""
    out = _OUT.print
    profile = None if hyps.calibration is None else hyps.calibration.profile
    out(f"{'#':>2} {'x':>9} {'y':>9} {'yaw°':>7} {'σx':>7} {'σy':>7} {'σyaw°':>6} {'prob':>6} {'inl':>5} {'fit':>5}")
    for k, c in enumerate(hyps.candidates, 1):
        sig = c.sigmas
        sx, sy, st = (f"{sig[0]:.3f}", f"{sig[1]:.3f}", f"{math.degrees(sig[2]):.2f}") if sig else ("-",) * 3
        out(
            f"{k:>2} {c.pose[0]:9.3f} {c.pose[1]:9.3f} {math.degrees(c.pose[2]):7.2f} "
            f"{sx:>7} {sy:>7} {st:>6} {c.probability:6.3f} {c.inlier_fraction:5.2f} "
            f"{fit_word(hyps.verdict_fit if k == 1 else c, rule, profile):>5}"
        )
    out(TABLE_LEGEND)
    for reason in hyps.ambiguity_reasons:
        out(f"AMBIGUOUS ({reason.code}): {reason.text}")
    for reason in hyps.consistency_reasons:
        out(f"NOT CONSISTENT WITH THIS MAP ({reason.code}): {reason.text}")
    if hyps.moved and hyps.stack is not None:
        out(f"MOVED: {hyps.stack.describe(first_number)}")
    if hyps.motion is not None:
        out(f"drive: {hyps.motion.note}; the poses are the last scan's")
    if hyps.trusted:
        out("verdict: trusted (one clear pose that explains the scan)")
    if hyps.calibration is not None:
        out(hyps.calibration.line())
    t = hyps.timing
    out(f"time: total {t['total_s']:.3f} s (EDT {t['edt_s']:.3f}, search {t['search_s']:.3f}, "
        f"covariance {t['covariance_s']:.3f})")
