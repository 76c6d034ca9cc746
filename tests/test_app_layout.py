"""Unit tests of the page's pure helpers: label layout, uncertainty scale, messages, legends.

No browser: `app.layout`, `app.messages`, `app.legend`, the export panel's rounding and
warning, the warm-up's wording, the camera's level test and the upload-ack purge.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from viser import transforms as tf

from app import layout, legend, messages, scene, warmup
from app.camera import is_level
from app.panels.export import origin_yaw_warning
from localizer import Candidate, ConfigError, ExportError, MapError, ScanError
from localizer.export import amcl_initial_pose_yaml, round_pose
from tests.test_app_unit import room


def _free(centres: np.ndarray, sizes: np.ndarray, discs: np.ndarray, gap: float = 0.0) -> bool:
    half = sizes / 2
    for c, h in zip(centres, half, strict=True):
        for x, y, r in discs:
            nearest = np.clip([x, y], c - h, c + h)
            if math.hypot(nearest[0] - x, nearest[1] - y) < r + gap - 1e-9:
                return False
    return True


def test_label_size_grows_with_the_text_and_the_font() -> None:
    w1, h1 = layout.label_size_px("#1")
    w2, h2 = layout.label_size_px("#10 (manual)")
    assert w2 > w1 and h1 == h2
    assert layout.label_size_px("#1", font_scale=2.2)[1] == pytest.approx(2 * h1)
    assert 12 * 1.1 < h1 < 2 * 12 * 1.1  # one line of a 13.2 px em, padded


def test_labels_of_a_tight_cluster_do_not_overlap() -> None:
    rng = np.random.default_rng(3)
    anchors = rng.normal(0.0, 6.0, size=(12, 2))  # twelve candidates within a few pixels
    sizes = np.array([layout.label_size_px(f"#{k + 1}") for k in range(12)])
    centres = layout.layout_labels(anchors, sizes)
    assert layout.boxes_overlap(centres, sizes + layout.LABEL_GAP_PX - 1e-6) == []
    np.testing.assert_array_equal(centres, layout.layout_labels(anchors, sizes))  # deterministic


def test_labels_stay_out_of_the_ring_and_off_the_arrows() -> None:
    anchors = np.array([[0.0, 0.0], [10.0, 2.0], [-8.0, -3.0]])
    sizes = np.array([layout.label_size_px("#1"), layout.label_size_px("#2"), layout.label_size_px("#6 (manual)")])
    ring = np.array([[0.0, 0.0, 30.0]])  # the selection ring around #1
    arrows = np.array([[[0.0, 0.0], [60.0, 0.0]], [[10.0, 2.0], [10.0, 60.0]]])
    centres = layout.layout_labels(anchors, sizes, ring, arrows, clearance=np.array([30.0, 4.0, 4.0]))
    assert _free(centres, sizes, ring)
    assert layout.boxes_overlap(centres, sizes) == []
    for seg in arrows:
        pts = seg[0] + np.linspace(0, 1, 50)[:, None] * (seg[1] - seg[0])
        for c, s in zip(centres, sizes, strict=True):
            assert not np.any(np.all(np.abs(pts - c) < s / 2, axis=1))
    assert np.hypot(*(centres[0] - anchors[0])) < 70  # still next to its candidate


def test_layout_checks_its_arguments() -> None:
    with pytest.raises(ValueError, match="same length"):
        layout.layout_labels(np.zeros((2, 2)), np.ones((3, 2)))
    assert layout.layout_labels(np.zeros((0, 2)), np.zeros((0, 2))).shape == (0, 2)


@pytest.mark.parametrize(("value", "expected"), [
    (0.3, 1.0), (1.0, 1.0), (1.01, 2.0), (2.0, 2.0), (2.5, 5.0), (7.0, 10.0), (19.9, 20.0), (51.0, 100.0),
    (float("nan"), 1.0),
])
def test_nice_ceil_rounds_up_to_1_2_5(value: float, expected: float) -> None:
    assert layout.nice_ceil(value) == expected


def test_auto_scale_draws_the_smallest_ellipse_at_least_8_px() -> None:
    mpp = 0.05
    minors = [0.049, 0.09, 0.3]  # metres
    s = layout.auto_scale(minors, mpp)
    assert min(minors) * s / mpp >= layout.MIN_ELLIPSE_PX
    assert s in (1, 2, 5, 10, 20, 50, 100)
    assert layout.auto_scale([0.5], mpp) == 1.0  # big enough already: true size
    assert layout.auto_scale([], mpp) == 1.0 and layout.auto_scale([1e-9], mpp) == 1000.0


def test_metres_per_pixel_of_a_top_down_camera() -> None:
    assert layout.metres_per_pixel(10.0, math.radians(90.0), 200) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="height > 0"):
        layout.metres_per_pixel(0.0, 1.0, 100)


def test_the_minor_diameter_of_the_95_percent_ellipse() -> None:
    cov = np.diag([0.04, 0.01])
    assert scene.ellipse_minor_diameter(cov) == pytest.approx(2 * 0.1 * math.sqrt(scene.CHI2_2DOF_95))


def test_keep_out_covers_arrows_ellipses_and_the_ring() -> None:
    lay = scene.map_layout(room())
    c = Candidate((1.0, 2.0, 0.0), 1.0, 0.5, 0.9, np.eye(3) * 1e-4, True)
    discs, segs = scene.keep_out([c, c], 1, lay, scale=10.0)
    assert len(discs) == 3 and len(segs) == 3  # two candidates, then the ring and the selected arrow
    assert discs[0, 2] == pytest.approx(max(0.15 * lay.marker, 10 * 0.01 * math.sqrt(scene.CHI2_2DOF_95)))
    assert discs[2, 2] == pytest.approx(scene.RING_MARKERS * lay.marker)


# Messages, in plain words.


def test_library_errors_become_plain_messages_with_their_detail() -> None:
    m = messages.from_error("Map rejected", MapError("bad.yaml: 'origin' must be a list of 3 numbers"))
    assert m.text == "This map cannot be used." and "'origin' must be" in m.detail
    assert m.notice_body == "This map cannot be used. bad.yaml: 'origin' must be a list of 3 numbers"  # one line
    for err, text in [(ScanError("x"), "scan file"), (ConfigError("x"), "setting"), (ExportError("x"), "exported")]:
        assert text in messages.from_error("t", err).text


def test_no_covariance_keeps_the_hessian_out_of_the_notice() -> None:
    note = "Hessian is not positive definite (eigenvalues -1.6e+04)"
    flat = Candidate((0.0, 0.0, 0.0), 1.0, 1.0, 1.0, None, False, note)
    m = messages.no_covariance(2, flat)
    assert "Candidate #3 is not pinned down" in m.notice_body and "Hessian" not in m.notice_body
    assert "eigenvalues" in m.detail


def test_merge_message_names_the_rule() -> None:
    m = messages.merged(0, 0.5, math.radians(20.0))
    assert m.title == "Same as #1" and "0.5 m and 20°" in m.text and m.color == "blue"
    assert messages.plain_text("**intel.yaml**: `x`") == "intel.yaml: x"


# Export numbers and the nav2 warning.


def test_amcl_numbers_are_rounded_like_the_pose_file() -> None:
    pose = (4.743270000000001, -0.39028399999999997, -0.038568659809696)
    text = amcl_initial_pose_yaml(round_pose(pose))
    doc = yaml.safe_load(text)["amcl"]["ros__parameters"]["initial_pose"]
    assert (doc["x"], doc["y"], doc["yaw"]) == (4.743, -0.39, -0.0386)
    assert "0000000" not in text and "9999999" not in text
    assert round_pose((-0.0001, 0.0, -0.00001)) == (0.0, 0.0, 0.0)  # no "-0.0"
    assert str(round_pose((-0.0001, 0.0, -0.00001))[0]) == "0.0"


def test_the_nav2_warning_appears_only_for_a_rotated_origin() -> None:
    assert origin_yaw_warning(0.0) == ""
    warning = origin_yaw_warning(3.14)
    assert "ignores the map origin's yaw" in warning and "3.140 rad" in warning and "179.9°" in warning


def test_the_wait_for_the_kernels_says_how_long() -> None:
    assert "Loading the search kernels (about 2 s)" in warmup.waiting_text(0.5, 2.0)
    assert "30 s so far, about 47 s to go" in warmup.waiting_text(30.0, 77.0)
    assert "longer than usual" in warmup.waiting_text(500.0, 77.0)


def test_legends_carry_the_drawn_colours() -> None:
    html = legend.candidates_legend()
    low, high = scene.probability_colour(0.0), scene.probability_colour(1.0)
    assert f"rgb{low}".replace(" ", "") in html.replace(" ", "") and f"rgb{high}".replace(" ", "") in html
    assert "rgb(0,114,178)" in html  # the scan's blue
    assert "0 m" in legend.distance_legend() and "2 m or more" in legend.distance_legend()
    prompt = legend.prompt("Click <here> & there")
    assert "cursor:crosshair" in prompt and "&lt;here&gt; &amp; there" in prompt


@pytest.mark.parametrize(("position", "look_at", "level"), [
    ((1.0, 1.99, 20.0), (1.0, 2.0, 0.0), True),
    ((1.0, -3.0, 20.0), (1.0, 2.0, 0.0), False),  # tilted 14°
    ((1.01, 2.0, 20.0), (1.0, 2.0, 0.0), False),  # straight down but east up
])
def test_a_camera_is_level_when_it_looks_down_north_up(position, look_at, level) -> None:
    forward = np.subtract(look_at, position) / np.linalg.norm(np.subtract(look_at, position))
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(forward, up)
    if np.linalg.norm(right) < 1e-9:
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)  # OpenCV: x right, y down, z forward
    R = np.column_stack([right, down, forward])
    assert is_level(tf.SO3.from_matrix(R).wxyz) is level
