"""What the browser tool knows, as plain Python: no viser, no threads other than its lock.

`AppState` holds the map, the scans, the search inputs and region, the candidates and
the selection, the click gesture in progress and the map generation that tells a stale
search result from a current one. Its methods are the page's state transitions; the
panels (`app.panels`) call them and then draw what changed. Nothing here knows about
clients: a later version can hold one `AppState` per browser tab.

Every method takes `AppState.lock` (an `RLock`); callers that change the state and draw
the change take it around both, so that no other thread draws in between.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from localizer import (
    Candidate,
    Hypotheses,
    HypothesisConfig,
    LaserScan,
    LocalizerError,
    OccupancyMap,
    Pose,
    PreparedMap,
    Region,
    Settings,
    prepare,
)
from localizer.calibrate_io import Calibration
from localizer.drive import Drive, odometry_poses
from localizer.export import candidate_pose_yaml
from localizer.scans import Upload

from .calibration import map_calibration, rejudge
from .inputs import SearchInputs as SearchInputs
from .inputs import SearchJob as SearchJob
from .verdicts import Verdict

#: Files with more scans than this start with only the first one selected (a moving robot).
MAX_DEFAULT_SCANS = 10
#: What a click on the map does in each mode, as the page says it.
MODES = {
    "select": "click a candidate to select it",
    "box": "click two corners of the box",
    "pose": "click the robot position, then a point it faces",
}
#: The prompt of each two-click gesture before its first click and after it.
PROMPTS = {
    "box": ("Click one corner of the search box in the map (or drag the box). Esc cancels.",
            "Now click the opposite corner. Esc cancels."),
    "pose": ("Click the robot's position in the map (or drag from it toward its heading). Esc cancels.",
             "Now click a point the robot faces. Esc cancels."),
}


@dataclass(frozen=True)
class Click:
    """What a click on the map did (`AppState.click`).

    Attributes
    ----------
    kind : ``"select"`` (``index`` is the candidate picked, ``None`` when none is near),
        ``"first"`` (the first of two clicks; `AppState.mode` says which gesture),
        ``"box"`` (the second corner; ``region`` is the new box, ``None`` when its
        corners do not differ) or ``"pose"`` (the second click; ``guess`` is the pose).
    point : the map-frame ``(x, y)`` clicked.
    """

    kind: Literal["select", "first", "box", "pose"]
    point: tuple[float, float]
    index: int | None = None
    region: Region | None = None
    guess: Pose | None = None


class AppState:
    """The page's state: map, scans, search inputs, candidates, selection, click gesture.

    Parameters
    ----------
    grid : the map (or the map prepared already); raises `MapError` when it cannot be
        searched (no occupied cell).
    scans : the scans loaded at start (may be empty).
    scan_name : how the page names them.
    scan_warnings : what the scan readers said about them.
    """

    def __init__(
        self,
        grid: OccupancyMap | PreparedMap,
        scans: Sequence[LaserScan] = (),
        scan_name: str = "",
        scan_warnings: Sequence[str] = (),
    ) -> None:
        self.lock = threading.RLock()
        self.prepared = grid if isinstance(grid, PreparedMap) else prepare(grid)
        #: Bumped by every `set_map`: a search result of an older generation is stale.
        self.generation = 0
        #: The map's profile for the verdicts (beside its YAML, in the cache, or learned on the page).
        self.calibration = map_calibration(self.prepared)
        self.scans: list[LaserScan] = []
        self.scan_name = ""
        self.scan_warnings: tuple[str, ...] = ()
        self.first = self.last = 0
        self.mount: Pose = (0.0, 0.0, 0.0)
        #: Where `mount` came from, as the page says it.
        self.mount_source = "none given: the lidar is taken to sit at the base"
        #: The last scan upload, read again when another bag topic is chosen.
        self.scan_upload: Upload | None = None
        #: A map YAML ``(name, text)`` and image ``(name, bytes)`` waiting for each other.
        self.pending_yaml: tuple[str, str] | None = None
        self.pending_image: tuple[str, bytes] | None = None
        self.inputs = SearchInputs.defaults()
        self.region: Region | None = None
        self.candidates: list[Candidate] = []
        #: The last search's result (its candidates come first in `candidates`), and its first scan.
        self.result: Hypotheses | None = None
        self.result_first = 0
        #: What the last search said about its result (kept while manual poses are added).
        self.verdict: Verdict | None = None
        #: The drive the last search's scans were taken on (`localizer.drive.Drive`), if any.
        self.motion: Drive | None = None
        self.selected: int | None = None
        self.mode = "select"
        self.first_click: tuple[float, float] | None = None
        self.last_click: tuple[float, float] | None = None
        #: View: ellipses at true size instead of the automatic scale; camera tilt allowed;
        #: the distance field shown instead of the occupancy image.
        self.true_size = False
        self.allow_tilt = False
        self.show_distance = False
        #: Ground metres per screen pixel of the last page that moved its camera.
        self.m_per_px: float | None = None
        self.set_scans(scans, scan_name, scan_warnings)

    # ------------------------------------------------------------------ map
    @property
    def grid(self) -> OccupancyMap:
        """The map (the one `prepared` was built from)."""
        return self.prepared.grid

    def set_map(self, grid: OccupancyMap | PreparedMap) -> None:
        """Use another map: drops the region, the candidates and any running search's result.

        Raises `MapError` (state unchanged) when the map cannot be searched. Prepare a
        map with `localizer.prepare` first to keep the slow part out of the lock.
        """
        prepared = grid if isinstance(grid, PreparedMap) else prepare(grid)
        calibration = map_calibration(prepared)
        with self.lock:
            self.prepared = prepared
            self.calibration = calibration
            self.generation += 1
            self.region = None
            self.clear_candidates()

    def offer_map_yaml(self, name: str, text: str) -> tuple[tuple[str, str], tuple[str, bytes]] | None:
        """Keep an uploaded map YAML; returns the YAML and image pair once both are here."""
        with self.lock:
            self.pending_yaml = (name, text)
            return self._take_pending_map()

    def offer_map_image(self, name: str, content: bytes) -> tuple[tuple[str, str], tuple[str, bytes]] | None:
        """Keep an uploaded map image; returns the YAML and image pair once both are here."""
        with self.lock:
            self.pending_image = (name, content)
            return self._take_pending_map()

    def _take_pending_map(self) -> tuple[tuple[str, str], tuple[str, bytes]] | None:
        """Both pending uploads, taken (cleared), or ``None`` while one is missing.

        The callers hold `lock` from storing their file to here: the two uploads arrive
        on two threads, and exactly one of them must take the pair.
        """
        if self.pending_yaml is None or self.pending_image is None:
            return None
        pair = (self.pending_yaml, self.pending_image)
        self.pending_yaml = self.pending_image = None
        return pair

    # ------------------------------------------------------------------ scans
    def set_scans(self, scans: Sequence[LaserScan], name: str, warnings: Sequence[str] = ()) -> None:
        """Use ``scans``: all of them when few, else the first one; the mount they carry."""
        with self.lock:
            self.scans, self.scan_name, self.scan_warnings = list(scans), name, tuple(warnings)
            n = len(self.scans)
            self.first, self.last = 0, (n - 1 if n <= MAX_DEFAULT_SCANS else 0)
            mount = next((s.T_base_lidar for s in self.scans if s.T_base_lidar is not None), None)
            self.mount = mount or (0.0, 0.0, 0.0)
            self.mount_source = (f"read from {name}" if mount is not None
                                 else "none in the file: the lidar is taken to sit at the base")

    def set_scan_range(self, first: int, last: int) -> tuple[int, int]:
        """Use scans ``first..last`` (inclusive), clamped to what is loaded; returns the range."""
        with self.lock:
            top = max(len(self.scans) - 1, 0)
            self.first = int(np.clip(int(first), 0, top))
            self.last = int(np.clip(int(last), self.first, top))
            return self.first, self.last

    @property
    def used_scans(self) -> list[LaserScan]:
        """The scans in the chosen index range."""
        with self.lock:
            return self.scans[self.first : self.last + 1]

    def overlay(self) -> tuple[list[LaserScan], list[Pose] | None]:
        """The scans to draw at a pose, with each one's base in that pose's frame: the last
        search's drive (registered), else the used scans placed by odometry when they are a
        drive, else the used scans as taken standing still (``None``).
        """
        with self.lock:
            if self.motion is not None:
                return list(self.motion.scans), list(self.motion.poses)
            scans = self.used_scans
            return scans, odometry_poses(scans)

    def set_mount(self, T_base_lidar: Pose) -> None:
        """The lidar mount, to base from lidar (overrides what the scans carry)."""
        with self.lock:
            self.mount = (float(T_base_lidar[0]), float(T_base_lidar[1]), float(T_base_lidar[2]))
            self.mount_source = "set by hand"

    # ------------------------------------------------------------------ search
    def set_inputs(self, inputs: SearchInputs) -> None:
        """The search settings as last entered (checked only when used)."""
        with self.lock:
            self.inputs = inputs

    def settings(self) -> Settings:
        """The settings for a search or a manual refine now; raises `ConfigError`."""
        with self.lock:
            return self.inputs.settings(self.region)

    def search_job(self) -> SearchJob:
        """Everything a search reads, in one consistent snapshot; raises `ConfigError`."""
        with self.lock:
            return SearchJob(self.prepared, tuple(self.used_scans), self.mount, self.settings(),
                             self.generation, self.first, self.calibration)

    def is_current(self, job: SearchJob) -> bool:
        """Whether ``job`` ran on the map in use now (not on one replaced since)."""
        with self.lock:
            return job.generation == self.generation

    def set_region(self, region: Region | None) -> None:
        """Search only ``region``, or the whole map (``None``)."""
        with self.lock:
            self.region = region

    # ------------------------------------------------------------------ candidates
    def set_result(self, hyps: Hypotheses, first_scan: int = 0) -> None:
        """Show a search result over the scans from ``first_scan`` on: candidates and verdict.

        The best candidate is selected.
        """
        with self.lock:
            self.candidates = list(hyps.candidates)
            self.result, self.result_first = (hyps if self.candidates else None), first_scan
            self.verdict = Verdict.of(hyps, first_scan) if self.candidates else None
            self.motion = hyps.motion if self.candidates else None
            self.selected = 0 if self.candidates else None

    # ------------------------------------------------------------------ calibration
    def set_calibration(self, calibration: Calibration, generation: int) -> bool:
        """Use a profile learned for the map of ``generation``; re-judge the result on screen.

        Returns ``False`` (nothing changed) when the map was replaced since, or the profile
        was learned on other map content. The candidates stay (the search does not read the
        profile); their probabilities, covariances and verdict become the calibrated ones
        (`localizer.calibrate.rescore`); manual poses added since and the selection stay.
        """
        with self.lock:
            profile = calibration.profile
            if generation != self.generation or (profile is not None and
                                                 profile.map_hash != self.prepared.content_hash):
                return False
            self.calibration = calibration
            hyps = self.result
            if hyps is None or profile is None:
                return True
            try:
                settings = self.settings()
            except LocalizerError:  # a setting typed in since is out of range: the default verdict rules
                settings = Settings()
            rejudged = rejudge(hyps, calibration, settings)
            self.result, manual = rejudged, self.candidates[len(hyps.candidates):]
            self.candidates = [*rejudged.candidates, *manual]
            self.verdict = Verdict.of(rejudged, self.result_first)
            return True

    @property
    def ambiguous(self) -> bool:
        """Whether the last search found its result ambiguous."""
        return self.verdict is not None and self.verdict.ambiguous

    @property
    def ambiguity_note(self) -> str:
        """Why, in words ("" when it is not)."""
        return " ".join(self.verdict.ambiguity) if self.verdict is not None else ""

    def clear_candidates(self) -> None:
        """No candidates, no selection, no verdict."""
        with self.lock:
            self.candidates, self.selected = [], None
            self.result = None
            self.verdict = None
            self.motion = None

    def add_candidate(self, candidate: Candidate) -> int:
        """Append a (manual) candidate and select it; returns its index."""
        with self.lock:
            self.candidates = [*self.candidates, candidate]
            self.selected = len(self.candidates) - 1
            return self.selected

    def same_hypothesis(self, pose: Pose, rule: HypothesisConfig) -> int | None:
        """The candidate that ``pose`` is the same hypothesis as, by the library's rule.

        Two poses are the same when they are closer than ``rule.nms_radius`` [m] and
        ``rule.nms_yaw`` [rad] (`localizer.HypothesisConfig`); of several, the nearest.
        """
        with self.lock:
            if not self.candidates:
                return None
            xyz = np.array([c.pose for c in self.candidates], dtype=float)
            dist = np.hypot(xyz[:, 0] - pose[0], xyz[:, 1] - pose[1])
            dyaw = np.abs((xyz[:, 2] - pose[2] + math.pi) % (2.0 * math.pi) - math.pi)
            same = (dist < rule.nms_radius) & (dyaw < rule.nms_yaw)
            if not same.any():
                return None
            return int(np.argmin(np.where(same, dist, np.inf)))

    def add_manual(self, candidate: Candidate, rule: HypothesisConfig) -> tuple[int, bool]:
        """Add a manual candidate, or select the one it is the same hypothesis as.

        Returns ``(index, merged)``: ``merged`` is ``True`` when an existing candidate
        within the distinctness radius was selected instead of adding a new one.
        """
        with self.lock:
            k = self.same_hypothesis(candidate.pose, rule)
            if k is not None:
                self.selected = k
                return k, True
            return self.add_candidate(candidate), False

    def select(self, k: int | None) -> bool:
        """Select candidate ``k`` (0-based) or none; returns ``False`` (unchanged) when out of range."""
        with self.lock:
            if k is not None and not 0 <= k < len(self.candidates):
                return False
            self.selected = k
            return True

    def nearest_candidate(self, x: float, y: float, radius: float) -> int | None:
        """Index of the candidate nearest to ``(x, y)``, if it is within ``radius`` [m]."""
        with self.lock:
            if not self.candidates:
                return None
            xy = np.array([c.pose[:2] for c in self.candidates])
            dist = np.hypot(xy[:, 0] - x, xy[:, 1] - y)
            k = int(np.argmin(dist))
            return k if dist[k] <= radius else None

    def export_yaml(self) -> tuple[int, Candidate, str]:
        """``(index, candidate, PoseWithCovarianceStamped YAML)`` of the selection.

        Raises `LocalizerError` when nothing is selected, `ExportError` when the selected
        candidate has no covariance.
        """
        with self.lock:
            k = self.selected
            if k is None or not 0 <= k < len(self.candidates):
                raise LocalizerError("no candidate selected")
            cand = self.candidates[k]
            return k, cand, candidate_pose_yaml(cand, f"candidate #{k + 1}", self.grid.frame_id)

    # ------------------------------------------------------------------ clicks
    def prompt(self) -> str:
        """What the next click does in the gesture under way (empty in select mode)."""
        with self.lock:
            if self.mode not in PROMPTS:
                return ""
            return PROMPTS[self.mode][0 if self.first_click is None else 1]

    def set_mode(self, mode: str) -> bool:
        """Start a click gesture (`MODES`); ``"pose"`` needs scans: returns ``False`` (select mode)."""
        if mode not in MODES:
            raise ValueError(f"mode must be one of {sorted(MODES)}, got {mode!r}")
        with self.lock:
            self.first_click = None
            if mode == "pose" and not self.scans:
                self.mode = "select"
                return False
            self.mode = mode
            return True

    def click(self, x: float, y: float, pick_radius: float) -> Click:
        """A click on the map at ``(x, y)``: select a candidate or go on with the gesture.

        In select mode the nearest candidate within ``pick_radius`` is selected. A box
        or pose gesture takes two clicks, then goes back to select mode; a box whose
        corners do not differ in x and y leaves the region as it was.
        """
        with self.lock:
            self.last_click = (x, y)
            if self.mode == "select":
                k = self.nearest_candidate(x, y, pick_radius)
                if k is not None:
                    self.selected = k
                return Click("select", (x, y), index=k)
            if self.first_click is None:
                self.first_click = (x, y)
                return Click("first", (x, y))
            (x0, y0), self.first_click = self.first_click, None
            mode, self.mode = self.mode, "select"
            if mode == "box":
                box = (min(x0, x), min(y0, y), max(x0, x), max(y0, y))
                if box[2] - box[0] <= 0 or box[3] - box[1] <= 0:
                    return Click("box", (x, y))
                self.region = box
                return Click("box", (x, y), region=box)
            return Click("pose", (x, y), guess=(x0, y0, math.atan2(y - y0, x - x0)))
