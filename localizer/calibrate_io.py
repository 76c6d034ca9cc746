"""Where a `MapProfile` is kept: a small YAML beside the map, and the prepared-map cache.

- **Beside the map**: ``MAP.globloc-profile.yaml`` next to ``MAP.yaml``, to commit with it;
  it names the map's content hash, and a profile of another map version is not used.
- **In the cache** (`localizer.cache.MapCache`): the item ``profile`` of the prepared
  map's entry, keyed by its content, so a map calibrated once is calibrated wherever
  the same map is opened (the GUI's upload, a ROS map topic).

`find_profile` looks beside the map first (the committed one wins), then in the cache.
A profile file that is malformed is refused in one line (`ProfileError`); one in the cache
that does not parse is ignored (the cache already checksums what it keeps).
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ._yaml import load_document
from .cache import MapCache
from .errors import LocalizerError
from .fileio import Guard, atomic_write, is_file, read_limited
from .prepared import PreparedMap
from .profile import MARGIN, MIN_P1, PROFILE_VERSION, MapProfile, Quantiles, unpack_cells

#: The cache item a profile is kept under.
CACHE_ITEM = "profile"
#: The profile YAML's name beside ``MAP.yaml``.
SUFFIX = ".globloc-profile.yaml"
#: The most values a profile YAML may hold (it has about 150).
MAX_NODES = 2_000


class ProfileError(LocalizerError):
    """A map profile that cannot be read."""


@dataclass(frozen=True)
class Calibration:
    """Whether a result's map was calibrated, from what, and how to calibrate it if not.

    Attributes
    ----------
    profile : the profile the verdicts used, or ``None``.
    where : where it was found (``"beside the map: PATH"``, ``"cache"``, ``"given"``).
    note : why a profile found was not used (another map version), else "".
    map_path : the map YAML the result was on, when known (for the command).
    """

    profile: MapProfile | None
    where: str = ""
    note: str = ""
    map_path: str = ""

    @property
    def calibrated(self) -> bool:
        """Whether the verdicts used a profile."""
        return self.profile is not None

    @property
    def command(self) -> str:
        """The one command that calibrates the map."""
        return f"globloc calibrate --map {self.map_path or 'MAP.yaml'} --log LOG"

    def line(self) -> str:
        """One line for the CLI."""
        if self.profile is None:
            why = f" ({self.note})" if self.note else ""
            return f"map: uncalibrated{why}: verdicts use the global defaults; calibrate it with: {self.command}"
        return f"map: calibrated from {self.profile.source} ({self.where})"

    def to_dict(self) -> dict[str, object]:
        """As ``--json`` prints it (``calibration``)."""
        p = self.profile
        out: dict[str, object] = {"calibrated": p is not None, "where": self.where, "note": self.note,
                                  "command": None if p is not None else self.command}
        if p is not None:
            out.update(source=p.source, n_used=p.n_used, kappa_scale=p.kappa_scale,
                       effective_points=p.effective_points, max_misfit=p.upper("misfit"),
                       min_inliers=p.lower("inliers"), max_see_through=p.upper("see_through"),
                       margin=p.margin, min_p1=p.min_p1, transparent_cells=len(p.transparent))
        return out


def beside(map_path: str | Path) -> Path:
    """``MAP.globloc-profile.yaml`` for ``MAP.yaml``."""
    path = Path(map_path)
    stem = path.stem if path.suffix in (".yaml", ".yml") else path.name
    return path.with_name(stem + SUFFIX)


def profile_text(profile: MapProfile) -> str:
    """The profile as YAML, with a comment that says what it is."""
    head = ("# globloc map profile: how this map's own scans fit it (globloc calibrate).\n"
            "# Commit it beside the map; globloc finds it by itself.\n")
    return head + yaml.safe_dump(profile.to_dict(), sort_keys=False, allow_unicode=True, default_flow_style=None)


def write_profile(path: str | Path, profile: MapProfile, guard: Guard | None = None) -> Path:
    """Write ``profile`` as YAML at ``path`` (atomically); ``guard``: what it may replace."""
    return atomic_write(Path(path), profile_text(profile).encode(), guard=guard)


def parse_profile(text: str, where: str) -> MapProfile:
    """A profile from its YAML text; `ProfileError` in one line when it is not one."""
    try:
        doc = load_document(text, MAX_NODES)
    except Exception as err:  # the YAML loader's errors, an alias, too many values
        raise ProfileError(f"{where}: not a globloc profile YAML ({type(err).__name__})") from None
    return profile_from_dict(doc, where)


def profile_from_dict(doc: Any, where: str) -> MapProfile:
    """A profile from the mapping `MapProfile.to_dict` gives; every field checked."""
    if not isinstance(doc, dict):
        raise ProfileError(f"{where}: not a globloc profile (a mapping of its fields expected)")
    version = doc.get("version")
    if type(version) is not int or version not in (1, PROFILE_VERSION):
        raise ProfileError(f"{where}: profile version {version!r}, this globloc reads "
                           f"{PROFILE_VERSION}: calibrate the map again")
    if version == 1:  # measured alike; its margin was for the spread from the 99th percentile
        doc = {k: v for k, v in doc.items() if k not in ("margin", "version")}
    out: dict[str, Any] = {}
    for name, spec in MapProfile.__dataclass_fields__.items():
        if name not in doc:
            if name in ("margin", "min_p1", "transparent", "tracked", "inliers_seen", "version"):
                continue
            raise ProfileError(f"{where}: profile has no '{name}'")
        value = doc[name]
        kind = str(spec.type)
        if kind == "Quantiles" or (kind == "Quantiles | None" and value is not None):
            out[name] = _quantiles(value, f"{where}: {name}")
        elif kind == "Quantiles | None":
            out[name] = None
        elif kind == "str":
            if not isinstance(value, str) or len(value) > 4096:
                raise ProfileError(f"{where}: {name} must be a short text")
            out[name] = value
        elif kind == "int":
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 10**9:
                raise ProfileError(f"{where}: {name} must be a count, got {value!r}")
            out[name] = value
        elif kind == "float":
            out[name] = _number(value, f"{where}: {name}", finite=name != "in95")
        elif kind == "bool":
            if not isinstance(value, bool):
                raise ProfileError(f"{where}: {name} must be true or false, got {value!r}")
            out[name] = value
        elif name == "transparent":
            try:
                out[name] = unpack_cells(value)
            except ValueError as err:
                raise ProfileError(f"{where}: {err}") from None
        elif kind == "dict[str, int]":
            if not isinstance(value, dict) or len(value) > 20 or not all(
                    isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) and v >= 0
                    for k, v in value.items()):
                raise ProfileError(f"{where}: {name} must map reasons to counts")
            out[name] = dict(value)
    out.setdefault("margin", MARGIN)  # a profile written before the margin was kept: the global one
    out.setdefault("min_p1", MIN_P1)
    if not (0.0 < out["kappa_scale"] < 1e6 and 0.0 < out["effective_points"] < 1e6 and 0.0 <= out["margin"] < 100
            and 0.0 <= out["min_p1"] <= 1.0):
        raise ProfileError(f"{where}: kappa_scale, effective_points, margin or min_p1 out of range")
    try:
        return MapProfile(**out)
    except ValueError as err:
        raise ProfileError(f"{where}: {err}") from None


def _number(value: Any, where: str, finite: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (finite and not math.isfinite(value)) \
            or abs(value) > 1e6:
        raise ProfileError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _quantiles(value: Any, where: str) -> Quantiles:
    if not isinstance(value, dict) or set(value) != {"levels", "values"}:
        raise ProfileError(f"{where}: quantiles must hold 'levels' and 'values'")
    levels, values = value["levels"], value["values"]
    if not isinstance(levels, list) or not isinstance(values, list) or len(levels) != len(values) \
            or not 1 <= len(levels) <= 50:
        raise ProfileError(f"{where}: levels and values must be lists of the same length (1-50)")
    lv = [_number(v, where) for v in levels]
    vv = [_number(v, where, finite=False) for v in values]
    if any(b <= a for a, b in itertools.pairwise(lv)) or not all(0.0 <= v <= 1.0 for v in lv):
        raise ProfileError(f"{where}: levels must rise within 0..1")
    if any(math.isnan(v) for v in vv) or any(b < a for a, b in itertools.pairwise(vv)):
        raise ProfileError(f"{where}: values must be numbers that do not fall")
    return Quantiles(tuple(lv), tuple(vv))


def read_profile(path: str | Path) -> MapProfile:
    """A profile YAML file (refused in one line when it is not one)."""
    path = Path(path)
    raw = read_limited(path, "profile", "record_bytes", ProfileError)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ProfileError(f"{path}: profile is not UTF-8 text") from None
    return parse_profile(text, str(path))


def save_to_cache(cache: MapCache, prepared: PreparedMap, profile: MapProfile) -> bool:
    """Keep ``profile`` with ``prepared`` in the cache; whether it was written."""
    blob = json.dumps(profile.to_dict(), allow_nan=True).encode()
    return cache.save(prepared.key, CACHE_ITEM, {"json": np.frombuffer(blob, np.uint8)})


def load_from_cache(cache: MapCache, prepared: PreparedMap) -> MapProfile | None:
    """The profile kept with ``prepared``, or ``None``."""
    stored = cache.load(prepared.key, CACHE_ITEM)
    if stored is None or "json" not in stored:
        return None
    try:
        return profile_from_dict(json.loads(bytes(stored["json"]).decode()), "cache")
    except (ProfileError, ValueError, KeyError, TypeError):  # not one: as if none was kept
        return None


def find_profile(prepared: PreparedMap, cache: MapCache | None = None) -> Calibration:
    """The profile of ``prepared``'s map: beside its YAML, else in the cache; `Calibration` says which.

    A profile beside the map learned on other map content is not used (the note says so).
    """
    map_path = prepared.grid.yaml_path  # only a map read from a file here has a folder to look in (not an upload)
    note = ""
    if map_path:
        path = beside(map_path)
        if is_file(path, "profile", ProfileError):
            profile = read_profile(path)
            if profile.map_hash == prepared.content_hash:
                return Calibration(profile, f"beside the map: {path}", map_path=map_path)
            note = f"{path} was learned on another version of this map"
    cache = cache if cache is not None else prepared.cache
    if cache is not None:
        found = load_from_cache(cache, prepared)
        if found is not None and found.map_hash == prepared.content_hash:
            return Calibration(found, "cache", map_path=map_path)
    return Calibration(None, note=note, map_path=map_path)
