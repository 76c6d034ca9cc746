"""Every stage's settings in one bundle, built the same way by the CLI, the GUI and scripts.

Each stage owns a small frozen config, validated where it is defined:

==========================  ================================  ==========================
`Settings` field            class                              read by
==========================  ================================  ==========================
``model``                   `localizer.model.ModelConfig`      σ², the loss: every J
``search``                  `localizer.search.SearchConfig`    method, region, top-K
``grid``                    `localizer.search.GridConfig`      ``--method grid``, manual
``bnb``                     `localizer.search.BnbConfig`       ``--method bnb``
``hypotheses``              `HypothesisConfig`                 distinctness, verdicts
``covariance``              `CovarianceConfig`                 the FD Hessian
``rank``                    `localizer.rank.RankConfig`        the ray model, its pool
``stack``                   `localizer.stack.StackConfig`      do stacked scans agree
``drive``                   `localizer.drive.DriveConfig`      scans from a short drive
==========================  ================================  ==========================

`Settings.from_options` takes flat option names (the CLI's flags without dashes, the
GUI's fields) and routes each to its stage; the branch-and-bound fields take a ``bnb_``
prefix, the ray model's ``rank_`` and the stack check's ``stack_`` and the drive's ``drive_`` (as its error
messages name them). `localizer.api.localize` hands each stage only its own config.

Examples
--------
>>> s = Settings.from_options(sigma_r=0.02, top_k=3, bnb_points=100)
>>> s.model.sigma_r, s.search.top_k, s.bnb.points
(0.02, 3, 100)
>>> Settings.from_options(sigma_q=1.0)
Traceback (most recent call last):
...
localizer.errors.ConfigError: unknown option sigma_q
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .covariance import CovarianceConfig
from .drive import DriveConfig
from .errors import ConfigError
from .hypotheses import HypothesisConfig
from .model import ModelConfig
from .rank import RankConfig
from .search.config import BnbConfig, GridConfig, SearchConfig
from .stack import StackConfig

if TYPE_CHECKING:
    from .profile import MapProfile

_STAGES: dict[str, tuple[type[Any], str]] = {
    "model": (ModelConfig, ""),
    "search": (SearchConfig, ""),
    "grid": (GridConfig, ""),
    "bnb": (BnbConfig, "bnb_"),
    "hypotheses": (HypothesisConfig, ""),
    "covariance": (CovarianceConfig, ""),
    "rank": (RankConfig, "rank_"),
    "stack": (StackConfig, "stack_"),
    "drive": (DriveConfig, "drive_"),
}

#: Option name → (stage, field of that stage's config).
OPTIONS: dict[str, tuple[str, str]] = {
    prefix + f.name: (stage, f.name)
    for stage, (cls, prefix) in _STAGES.items()
    for f in dataclasses.fields(cls)
}


@dataclass(frozen=True)
class Settings:
    """The configs of every stage; defaults where not given."""

    model: ModelConfig = field(default_factory=ModelConfig)
    search: SearchConfig = field(default_factory=SearchConfig)
    grid: GridConfig = field(default_factory=GridConfig)
    bnb: BnbConfig = field(default_factory=BnbConfig)
    hypotheses: HypothesisConfig = field(default_factory=HypothesisConfig)
    covariance: CovarianceConfig = field(default_factory=CovarianceConfig)
    rank: RankConfig = field(default_factory=RankConfig)
    stack: StackConfig = field(default_factory=StackConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)

    @classmethod
    def from_options(cls, **options: Any) -> Settings:
        """Settings from flat options (see `OPTIONS`); raises `ConfigError` on a bad one."""
        return cls().replace(**options)

    def with_profile(self, profile: MapProfile | None) -> Settings:
        """These settings as a map calibrated with ``profile`` scales its covariances (its κ
        from its own NEES); unchanged for an uncalibrated map.
        """
        return self if profile is None else self.replace(kappa_scale=profile.kappa_scale)

    def replace(self, **options: Any) -> Settings:
        """A copy with some flat options changed (see `OPTIONS`)."""
        per_stage: dict[str, dict[str, Any]] = {}
        for name, value in options.items():
            if name not in OPTIONS:
                raise ConfigError(f"unknown option {name}")
            stage, attr = OPTIONS[name]
            per_stage.setdefault(stage, {})[attr] = value
        changed = {
            stage: dataclasses.replace(getattr(self, stage), **values) for stage, values in per_stage.items()
        }
        return dataclasses.replace(self, **changed)
