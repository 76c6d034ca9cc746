"""Tests of localizer.settings (flat options routed to each stage) and of every stage's checks."""

from __future__ import annotations

import dataclasses
import math

import pytest

from localizer.covariance import CovarianceConfig
from localizer.errors import ConfigError
from localizer.hypotheses import HypothesisConfig
from localizer.model import ModelConfig
from localizer.search import BnbConfig, GridConfig, SearchConfig
from localizer.settings import OPTIONS, Settings

STAGES = ("model", "search", "grid", "bnb", "hypotheses", "covariance", "rank", "stack", "drive")

# A valid value, different from the default, for every option.
NON_DEFAULT = {
    "sigma_r": 0.02,
    "sigma_theta": 0.01,
    "sigma_map": 0.04,
    "loss": "mixture",
    "truncation": 2.5,
    "random_weight": 0.1,
    "inlier_sigmas": 2.0,
    "method": "grid",
    "region": (0.0, -1.0, 4.0, 3.0),
    "top_k": 3,
    "fine_points": 360,
    "xy_step": 0.5,
    "yaw_step": math.radians(2.0),
    "levels": 3,
    "coarse_points": 60,
    "refine_count": 40,
    "bnb_points": 40,
    "bnb_depth": 4,
    "bnb_refine_levels": 1,
    "bnb_margin": math.inf,
    "bnb_tau_start": 0.2,
    "bnb_dives": 8,
    "bnb_heading_quantile": 0.9,
    "nms_radius": 0.3,
    "nms_yaw": math.radians(10.0),
    "effective_points": 20.0,
    "ambiguity_ratio": 0.5,
    "max_sigma_xy": 0.2,
    "max_sigma_yaw": math.radians(3.0),
    "min_inliers": 0.4,
    "max_see_through": 0.3,
    "max_misfit": 1.5,
    "fd_steps": (0.02, 0.03, 0.01),
    "calibration": "neff",
    "cell_m": 1.0,
    "neff_points": 20.0,
    "kappa_scale": 2.0,
    "rank_pool": 8,
    "rank_see_through_m": 0.5,
    "rank_see_through_weight": 1.0,
    "rank_free_weight": 0.5,
    "rank_max_margin": 0.1,
    "stack_tolerance_m": 0.2,
    "stack_tolerance_yaw": math.radians(4.0),
    "stack_min_overlap": 0.5,
    "stack_enabled": False,
    "drive_stationary": True,
    "drive_min_motion_m": 0.1,
    "drive_min_motion_yaw": math.radians(3.0),
    "drive_max_distance_m": 8.0,
    "drive_max_turn": math.radians(180.0),
    "drive_max_duration_s": 60.0,
    "drive_max_scans": 8,
    "drive_correction_m": 0.2,
    "drive_correction_per_m": 0.1,
    "drive_correction_yaw": math.radians(2.0),
    "drive_correction_yaw_per_m": math.radians(3.0),
    "drive_min_overlap": 0.7,
}


def test_the_table_covers_every_option():
    assert set(NON_DEFAULT) == set(OPTIONS)


def test_option_names_do_not_collide():
    """Every field of every stage has its own flat name (a collision would drop one)."""
    fields = [(stage, f.name) for stage in STAGES for f in dataclasses.fields(getattr(Settings(), stage))]
    assert len(OPTIONS) == len(fields)
    assert sorted(OPTIONS.values()) == sorted(fields)
    for prefix in ("bnb", "rank", "stack"):
        assert all(name.startswith(prefix + "_") for name, (stage, _) in OPTIONS.items() if stage == prefix)


@pytest.mark.parametrize("name", sorted(NON_DEFAULT))
def test_from_options_routes_each_option_to_its_stage(name):
    value = NON_DEFAULT[name]
    stage, attr = OPTIONS[name]
    default = Settings()
    assert getattr(getattr(default, stage), attr) != value  # the table changes something
    s = Settings.from_options(**{name: value})
    assert getattr(getattr(s, stage), attr) == value
    # and nothing else: every other field of that stage, and every other stage, keep the defaults
    for other in STAGES:
        if other != stage:
            assert getattr(s, other) == getattr(default, other)
    assert dataclasses.replace(getattr(s, stage), **{attr: getattr(getattr(default, stage), attr)}) == getattr(
        default, stage
    )


def test_from_options_with_every_option_at_once():
    s = Settings.from_options(**NON_DEFAULT)
    for name, value in NON_DEFAULT.items():
        stage, attr = OPTIONS[name]
        assert getattr(getattr(s, stage), attr) == value
    assert s.model == ModelConfig(sigma_r=0.02, sigma_theta=0.01, sigma_map=0.04, loss="mixture", truncation=2.5,
                                  random_weight=0.1, inlier_sigmas=2.0)
    assert s.bnb == BnbConfig(points=40, depth=4, refine_levels=1, margin=math.inf, tau_start=0.2, dives=8,
                               heading_quantile=0.9)
    assert s.covariance == CovarianceConfig(fd_steps=(0.02, 0.03, 0.01), calibration="neff", cell_m=1.0,
                                            neff_points=20.0, kappa_scale=2.0)


def test_no_options_are_the_defaults():
    s = Settings.from_options()
    assert s == Settings()
    assert s.model == ModelConfig() and s.search == SearchConfig() and s.grid == GridConfig()
    assert s.bnb == BnbConfig() and s.hypotheses == HypothesisConfig() and s.covariance == CovarianceConfig()
    assert s.search.method == "bnb"


@pytest.mark.parametrize("name", ["sigma_q", "points", "bnb_xy_step", "bnb_bnb_points", "search", "model", ""])
def test_unknown_option_is_a_config_error(name):
    with pytest.raises(ConfigError, match="unknown option"):
        Settings.from_options(**{name: 1})
    with pytest.raises(ConfigError, match="unknown option"):
        Settings().replace(**{name: 1})


def test_replace_keeps_every_other_field():
    s = Settings.from_options(
        top_k=3, sigma_r=0.02, bnb_points=50, region=(0.0, 0.0, 2.0, 2.0), fd_steps=(0.1, 0.1, 0.1)
    )
    r = s.replace(xy_step=0.5)
    assert r.grid.xy_step == 0.5 and s.grid.xy_step == GridConfig().xy_step  # a copy: s is unchanged
    assert r.search == s.search and r.model == s.model and r.bnb == s.bnb
    assert r.hypotheses == s.hypotheses and r.covariance == s.covariance
    assert dataclasses.replace(r.grid, xy_step=s.grid.xy_step) == s.grid
    # within one stage: the other fields of the stage stay
    t = s.replace(method="grid")
    assert t.search == SearchConfig(method="grid", region=(0.0, 0.0, 2.0, 2.0), top_k=3)
    assert t.model == s.model and t.bnb == s.bnb
    # replace back gives the original
    assert t.replace(method="bnb") == s
    assert s.replace() == s


def test_replace_with_a_bad_value_raises_and_leaves_the_settings_alone():
    s = Settings.from_options(top_k=3)
    with pytest.raises(ConfigError, match="xy_step"):
        s.replace(top_k=4, xy_step=-1.0)
    assert s.search.top_k == 3 and s.grid == GridConfig()


def test_settings_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        Settings().model = ModelConfig()  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        Settings().search.top_k = 2  # type: ignore[misc]


def test_flat_and_direct_construction_name_the_same_field():
    with pytest.raises(ConfigError) as direct:
        BnbConfig(points=0)
    with pytest.raises(ConfigError) as flat:
        Settings.from_options(bnb_points=0)
    assert str(direct.value) == str(flat.value)
    assert "bnb_points" in str(flat.value) and "\n" not in str(flat.value)


# --- each stage rejects its bad values, naming the field -----------------------------------


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"method": "magic"}, "method must be one of"),
        ({"method": ""}, "method must be one of"),
        ({"region": (1, 1, 0, 2)}, "region"),
        ({"region": (0, 1, 2, 1)}, "region"),
        ({"region": (0, 0, math.nan, 2)}, "region"),
        ({"region": (0, 0, math.inf, 2)}, "region"),
        ({"region": (0.0, 0.0, 1.0)}, "region"),
        ({"top_k": 0}, "top_k"),
        ({"fine_points": 0}, "fine_points"),
    ],
)
def test_bad_search_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        SearchConfig(**kwargs)
    with pytest.raises(ConfigError, match=match):
        Settings.from_options(**kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"xy_step": 0.0}, "xy_step"),
        ({"xy_step": -0.1}, "xy_step"),
        ({"xy_step": math.nan}, "xy_step"),
        ({"xy_step": math.inf}, "xy_step"),
        ({"yaw_step": 0.0}, "yaw_step"),
        ({"yaw_step": 1e-9}, "yaw_step must be >="),
        ({"levels": 40}, "levels"),
        ({"levels": -1}, "levels"),
        ({"coarse_points": 0}, "coarse_points"),
        ({"refine_count": 0}, "refine_count"),
    ],
)
def test_bad_grid_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        GridConfig(**kwargs)
    with pytest.raises(ConfigError, match=match):
        Settings.from_options(**kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"points": 0}, "bnb_points"),
        ({"depth": 0}, "bnb_depth"),
        ({"depth": 13}, "bnb_depth"),
        ({"refine_levels": -1}, "bnb_refine_levels"),
        ({"refine_levels": 13}, "bnb_refine_levels"),
        ({"margin": -1.0}, "bnb_margin"),
        ({"margin": math.nan}, "bnb_margin"),
        ({"tau_start": 0.0}, "bnb_tau_start"),
        ({"tau_start": math.inf}, "bnb_tau_start"),
        ({"dives": -1}, "bnb_dives"),
    ],
)
def test_bad_bnb_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        BnbConfig(**kwargs)
    with pytest.raises(ConfigError, match=match):
        Settings.from_options(**{f"bnb_{k}": v for k, v in kwargs.items()})


def test_bnb_config_edge_values_are_valid():
    assert BnbConfig(margin=math.inf).margin == math.inf
    assert BnbConfig(margin=0.0).margin == 0.0
    assert BnbConfig(margin=None).margin is None
    assert BnbConfig(dives=0, refine_levels=0, depth=12, points=1).dives == 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"nms_radius": 0.0}, "nms_radius"),
        ({"nms_radius": math.nan}, "nms_radius"),
        ({"nms_yaw": -0.1}, "nms_yaw"),
        ({"effective_points": 0.0}, "effective_points"),
        ({"ambiguity_ratio": 0.0}, "ambiguity_ratio"),
        ({"ambiguity_ratio": 1.5}, "ambiguity_ratio"),
        ({"ambiguity_ratio": math.nan}, "ambiguity_ratio"),
    ],
)
def test_bad_hypothesis_config(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        HypothesisConfig(**kwargs)
    with pytest.raises(ConfigError, match=match):
        Settings.from_options(**kwargs)


@pytest.mark.parametrize(
    "fd_steps",
    [(0.05, 0.05), (0.05, 0.05, 0.0), (0.05, -0.05, 0.01), (math.nan, 0.05, 0.01), (0.05, 0.05, math.inf),
     (0.1, 0.1, 0.1, 0.1)],
)
def test_bad_covariance_config(fd_steps):
    with pytest.raises(ConfigError, match="fd_steps"):
        CovarianceConfig(fd_steps=fd_steps)
    with pytest.raises(ConfigError, match="fd_steps"):
        Settings.from_options(fd_steps=fd_steps)


def test_covariance_steps_default_to_one_cell_and_one_degree():
    assert CovarianceConfig().steps(0.05) == (0.05, 0.05, math.radians(1.0))
    assert CovarianceConfig(fd_steps=(0.1, 0.2, 0.3)).steps(0.05) == (0.1, 0.2, 0.3)
