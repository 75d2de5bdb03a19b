"""The ``auto`` tiling rule (image size and ground sampling -> tiles) and the warning for a
forced tiling that rescales ears far from the detector's training scale.

The rule's constants come from the bundled model's training scale and from F1 against the
ear scale on its training (GWHD 2020 sample) and validation (simulator) images
(docs/methods/ears.md#tiling); these tests check the rule itself, with the blob detector or
tiny ONNX graphs.
"""

from __future__ import annotations

import math
from itertools import pairwise

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from phenofuse.ears import EarParams, detect_ears, ears_capture
from phenofuse.ears.density import ground_sampling_mm
from phenofuse.ears.qc import qc_record
from phenofuse.ears.tiling import (
    BEST_SCALE,
    MIN_SCALE,
    TRAINING_GSD_MM,
    USABLE_SCALE,
    ear_layer_gsd_mm,
    plan_tiling,
    tile_image,
    tile_to_image,
)

INPUT = (1024, 1024)
#: The thesis RGB camera: 2560 px over 44.3°.
THESIS = (2560, 44.3)


def thesis_gsd(distance_m: float) -> float:
    return ground_sampling_mm(THESIS[0], THESIS[1], distance_m)


def cover_and_overlap(plan, w: int, h: int) -> tuple[int, float]:
    """Least tile count over the pixels, and the least overlap (share of a tile) between
    neighbours along x and y."""
    cover = np.zeros((h, w), np.int32)
    for t in plan.tiles:
        cover[t.y0 : t.y1, t.x0 : t.x1] += 1
    xs = sorted({(t.x0, t.x1) for t in plan.tiles})
    ys = sorted({(t.y0, t.y1) for t in plan.tiles})
    shares = [(a[1] - b[0]) / (a[1] - a[0]) for seq in (xs, ys) for a, b in pairwise(seq)]
    return int(cover.min()), min(shares, default=1.0)


@pytest.mark.parametrize(
    ("shape", "gsd", "mode", "grid", "scale"),
    [
        # GWHD-like 1024 x 1024 images, distance unknown: the whole image at 0.85, padded
        ((1024, 1024), None, "none", (1, 1), (0.85, 0.85)),
        ((640, 640), None, "none", (1, 1), (0.85, 0.85)),
        # the thesis capture, distance unknown: 2 x 2 overlapping tiles (no junction)
        ((2048, 2560), None, "overlap", (2, 2), (0.72, 0.85)),
        # the thesis capture with the ear layer at the simulator's 0.8 m (its training
        # scale): 2 x 2; at 1.4 m ears are 0.57 x as large in pixels: 4 x 3 tiles
        ((2048, 2560), thesis_gsd(0.8), "overlap", (2, 2), (0.72, 0.77)),
        ((2048, 2560), thesis_gsd(1.4), "overlap", (4, 3), (1.35, 1.30)),
        # a half-size thesis capture at 0.8 m: tiles enlarged to bring ears to scale
        ((1024, 1280), 2 * thesis_gsd(0.8), "overlap", (2, 2), (1.44, 1.54)),
        # a 12 MP phone image, distance unknown
        ((3000, 4000), None, "overlap", (4, 3), (0.85, 0.85)),
    ],
)
def test_rule_sizes_and_gsds(shape, gsd, mode, grid, scale):
    plan = plan_tiling(shape, EarParams(), INPUT, gsd)
    assert (plan.mode, plan.grid) == (mode, grid), plan.describe()
    np.testing.assert_allclose(plan.scale, scale, atol=0.006)  # tile sizes are whole pixels
    assert plan.basis == ("image_size" if gsd is None else "stereo")
    assert plan.warning is None and plan.requested == "auto"
    h, w = shape
    least, overlap = cover_and_overlap(plan, w, h)
    assert least >= 1 and overlap >= 0.2 - 1e-3  # every pixel seen; tile_overlap at least
    for t in plan.tiles:  # nothing enlarged by the letterbox: every tile fills its canvas
        assert t.canvas == INPUT and t.out_width <= 1024 and t.out_height <= 1024


@pytest.mark.parametrize("distance_m", [0.5, 0.7, 0.79, 0.9, 1.1, 1.3, 1.6, 2.0])
@pytest.mark.parametrize("size", [(2560, 2048), (1024, 1024), (1920, 1080), (4000, 3000)])
def test_rule_brings_ears_to_the_training_scale(size, distance_m):
    """Whatever the image and distance: the relative ear scale lies in [MIN_SCALE,
    BEST_SCALE] on each axis, and one tile fewer on an axis would fall below MIN_SCALE."""
    w, h = size
    gsd = ground_sampling_mm(w, 44.3, distance_m)
    p = EarParams()
    # the training scale, but never more than tiling_max_enlargement (leaf texture)
    s_ref = min(gsd / TRAINING_GSD_MM, p.tiling_max_enlargement)
    plan = plan_tiling((h, w), p, INPUT, gsd)
    capped = gsd / TRAINING_GSD_MM > p.tiling_max_enlargement
    assert plan.basis == ("stereo,capped" if capped else "stereo")
    for s, n, length in zip(plan.scale, plan.grid, size, strict=True):
        rel = s / s_ref
        assert MIN_SCALE - 0.005 <= rel <= BEST_SCALE + 0.005, (plan.describe(), rel)
        if n > 1:  # the largest scale n - 1 tiles could reach is too small
            fewer = 1024 * ((n - 1) - (n - 2) * p.tile_overlap) / length
            assert fewer / s_ref < MIN_SCALE
    assert MIN_SCALE - 0.005 <= plan.relative_scale <= BEST_SCALE + 0.005


def test_padded_tile_maps_boxes_back(blob_detector):
    """A 1024 x 1024 image is shrunk to 870 px and padded, not enlarged: boxes come back in
    image pixels (within the 1 / 0.85 px of a detector pixel), none from the padding."""
    img = np.zeros((1024, 1024, 3), np.uint8)
    truth = np.array([[100, 100, 160, 130], [900, 950, 1000, 1020], [500, 20, 530, 90]])
    for x0, y0, x1, y1 in truth:
        img[y0:y1, x0:x1, 0] = 255
    p = EarParams()
    det = detect_ears(img, blob_detector(p), p)
    assert det.plan.describe() == "auto:none_1x1@0.85x0.85"
    (tile,) = det.tiles
    padded = tile_image(img, tile, 114)
    assert padded.shape == (1024, 1024, 3) and (padded[880:, :, 1] == 114).all()
    got = det.boxes[np.argsort(det.boxes[:, 0]), :4]
    want = truth[np.argsort(truth[:, 0])]
    assert np.abs(got - want).max() <= 1 / 0.85 + 0.5
    # a detection centred in the padding is dropped
    assert len(tile_to_image(np.array([[900.0, 900, 950, 950, 0.9]]), tile)) == 0


def test_ear_layer_distance_from_depth():
    """The 10th percentile of the plausible depths: the canopy top, not the soil."""
    p = EarParams()
    depth = np.full((100, 100), 1.6)  # soil
    depth[:20] = 0.8  # ear layer, a fifth of the image
    depth[20:30] = np.nan
    depth[30:32] = 9.0  # outside depth_range_m
    assert ear_layer_gsd_mm(depth, 2560, 44.3, p) == pytest.approx(thesis_gsd(0.8))
    assert ear_layer_gsd_mm(None, 2560, 44.3, p) is None
    assert ear_layer_gsd_mm(np.full((5, 5), 1.0), 2560, 44.3, p) is None  # < 50 depths


def test_configured_ground_sampling_when_no_stereo():
    p = EarParams(tiling_ground_sampling_mm=thesis_gsd(1.4))
    plan = plan_tiling((2048, 2560), p, INPUT)
    assert plan.basis == "configured" and plan.grid == (4, 3)
    # a measured (stereo) value comes first
    assert plan_tiling((2048, 2560), p, INPUT, thesis_gsd(0.8)).grid == (2, 2)


@pytest.mark.parametrize(
    ("tiling", "shape", "rel", "warned"),
    [
        ("grid", (1024, 1024), 2.0, True),  # the issue: GWHD images upsampled 2 x
        ("none", (2048, 2560), math.sqrt(0.4 * 0.5), True),  # a thesis capture shrunk 2.5 x
        ("grid", (2048, 2560), math.sqrt(0.8), False),  # the thesis: its training tiles
        ("none", (1024, 1024), 1.0, False),
        ("overlap", (2048, 2560), math.sqrt(0.8), False),
    ],
)
def test_forced_tiling_warning(tiling, shape, rel, warned):
    plan = plan_tiling(shape, EarParams(tiling=tiling), INPUT)
    assert plan.relative_scale == pytest.approx(rel, abs=1e-3)
    assert (plan.warning is not None) == warned
    assert warned == (not USABLE_SCALE[0] <= rel <= USABLE_SCALE[1])
    if warned:
        assert f"tiling = '{tiling}'" in plan.warning and f"{rel:.2f} x" in plan.warning
        assert "tiling = 'auto'" in plan.warning


def test_forced_misscaled_tiling_flags_the_capture(blob_detector):
    """Pipeline side: ears_capture carries the qc flag, qc_record makes it a warning that
    says what to set."""
    img = np.zeros((1024, 1024, 3), np.uint8)
    img[100:140, 100:130, 0] = 255
    p = EarParams(tiling="grid")
    res = ears_capture(img, blob_detector(p), p, hfov_deg=20.0, vfov_deg=20.0)
    flag = "ear_tiling_misscaled:grid:2.00:image_size"
    assert flag in res.qc and res.summary()["tiling"]["relative_scale"] == 2.0
    q = qc_record(flag, p.default_ear_distance_m)
    assert q.code == "ear_tiling_misscaled" and q.severity == "warning"
    assert "2.00 x as large" in q.message and "tiling = 'auto'" in q.fix
    auto = ears_capture(img, blob_detector(), EarParams(), hfov_deg=20.0, vfov_deg=20.0)
    assert not any(f.startswith("ear_tiling_misscaled") for f in auto.qc)
    assert auto.summary()["tiling"]["mode"] == "none" and auto.corrected_count == 1


def test_cli_warns_about_a_forced_misscaled_tiling(tmp_path, onnx_graphs):
    from phenofuse.cli import app

    out = np.zeros((1, 300, 6), np.float32)
    out[0, 0] = [512, 512, 100, 60, 0.9, 1.0]
    model = onnx_graphs["constant"](tmp_path / "m.onnx", out)
    image = tmp_path / "gwhd_like.png"
    cv2.imwrite(str(image), np.full((1024, 1024, 3), 90, np.uint8))
    runner = CliRunner()
    args = ["ears", "detect", str(image), "--out", str(tmp_path / "o"), "--model", str(model)]
    forced = runner.invoke(app, [*args, "--tiling", "grid"])
    assert forced.exit_code == 0, forced.output
    assert "warning" in forced.output and "2.00 x as large" in forced.output
    default = runner.invoke(app, args)
    assert default.exit_code == 0 and "warning" not in default.output
    assert '"mode": "none"' in (tmp_path / "o" / "gwhd_like.json").read_text()
    # with the ground sampling given, the thesis' grid on a 1024 image is in scale
    gsd = f"{TRAINING_GSD_MM * 2:.3f}"
    in_scale = runner.invoke(app, [*args, "--tiling", "grid", "--gsd-mm", gsd])
    assert in_scale.exit_code == 0 and "warning" not in in_scale.output
    bad = runner.invoke(app, [*args, "--tiling", "tiles"])
    assert bad.exit_code == 2 and "auto, grid, overlap or none" in bad.output
