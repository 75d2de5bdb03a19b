"""Simulated ear labels, the YOLO dataset writer/reader, centre-point targets, ignore scoring."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.ears import EarParams
from phenofuse.ears.metrics import match_with_ignore
from phenofuse.ears.simdata import (
    ear_boxes,
    sim_conditions,
    simulated_ear_images,
    write_yolo_dataset,
)
from phenofuse.ears.train.data import STRIDE, encode_targets, load_folder, random_sample


def test_ear_boxes_split_labelled_and_ignore():
    ids = np.full((50, 60), -1, np.int32)
    ids[5:25, 10:20] = 0  # 200 px
    ids[30:33, 40:43] = 2  # 9 px: barely visible
    boxes, ignore, keep = ear_boxes(ids, min_visible_px=50)
    np.testing.assert_array_equal(boxes, [[10, 5, 20, 25]])  # pixel edges, end exclusive
    np.testing.assert_array_equal(ignore, [[40, 30, 43, 33]])
    np.testing.assert_array_equal(keep, [0])
    b, i, k = ear_boxes(np.full((4, 4), -1), 1)
    assert b.shape == i.shape == (0, 4) and k.size == 0


def test_match_with_ignore_drops_detections_on_ignore_regions():
    truth = np.array([[0, 0, 10, 10.0]])
    ignore = np.array([[50, 50, 60, 60.0]])
    pred = np.array(
        [
            [0, 0, 10, 10, 0.9],  # TP
            [51, 51, 59, 59, 0.8],  # on the ignore region: neither TP nor FP
            [100, 100, 110, 110, 0.7],  # FP
        ]
    )
    assert match_with_ignore(pred, truth, ignore) == (1, 1, 0)
    assert match_with_ignore(pred[:1], np.zeros((0, 4)), ignore) == (0, 1, 0)
    assert match_with_ignore(np.zeros((0, 5)), truth, ignore) == (0, 0, 1)


def test_conditions_cover_stages_skies_and_awns():
    c = sim_conditions(12, seed=3)
    assert len({x["seed"] for x in c}) == 12
    stages = [x["stage_bbch"] for x in c]
    assert min(stages) < 60 and max(stages) > 84  # heading -> maturity
    assert {x["cloudiness"] for x in c} == {0.0, 0.4, 0.95}
    assert {x["awns"] for x in c} == {True, False}
    assert c == sim_conditions(12, seed=3)  # deterministic


@pytest.fixture(scope="module")
def tiny_sim():
    # 256 x 205 px: a fast render whose truth is still real (ears, occlusion, labels)
    return list(simulated_ear_images(sim_conditions(1, seed=11), resolution_scale=0.1))


def test_simulated_image_truth_is_consistent(tiny_sim):
    (im,) = tiny_sim
    assert im.rgb.shape == (205, 256, 3) and im.rgb.dtype == np.uint16
    assert len(im.boxes) > 10
    # every labelled box encloses ear pixels, and the union of boxes covers the ear mask
    covered = np.zeros_like(im.ear_mask)
    for x0, y0, x1, y1 in np.concatenate([im.boxes, im.ignore]).astype(int):
        assert im.ear_mask[y0:y1, x0:x1].any()
        covered[y0:y1, x0:x1] = True
    assert covered[im.ear_mask].all()
    # ears sit in the upper canopy: between the camera (0) and the ground (1.6 m)
    assert 0.5 < im.ear_depth_m < 1.5 and 0.5 < im.centre_depth_m < 1.6
    assert im.in_frame >= len(im.boxes) * 0.8


def test_yolo_dataset_round_trip(tiny_sim, tmp_path):
    (im,) = tiny_sim
    n = write_yolo_dataset(iter(tiny_sim), tmp_path, EarParams(tiling="grid"))
    assert n == 4  # the thesis' 2 x 2 grid
    items = load_folder(tmp_path)
    assert len(items) == 4 and all(it.rgb.shape == (1024, 1024, 3) for it in items)
    # the quarters, scaled back to image pixels, hold the labelled ears (cut ones once or
    # twice, those mostly outside a quarter are dropped there)
    total = sum(len(it.boxes) for it in items)
    assert len(im.boxes) * 0.8 <= total <= len(im.boxes) * 1.5
    for it in items:
        assert (it.boxes[:, 2] > it.boxes[:, 0]).all() and (it.boxes >= -1e-6).all()
        assert (it.boxes <= 1024 + 1e-6).all()
    # the mask PNGs hold the ear share: scaled back to image pixels, every ear pixel once
    # (8-bit rounding of the share and bilinear enlarging of this small image: 3 %)
    tiles = quarters(im)
    ear_px = sum(
        it.mask.mean() / 255 * t.width * t.height for it, t in zip(items, tiles, strict=True)
    )
    assert ear_px == pytest.approx(im.ear_mask.sum(), rel=0.03)


def quarters(im):
    from phenofuse.ears.tiling import make_tiles

    return make_tiles(im.rgb.shape, EarParams(tiling="grid"))


def test_random_sample_moves_the_mask_with_the_image():
    """The crop, scale, flips and transposition are applied to the mask as to the image."""
    from phenofuse.ears.train.data import LabelledImage, mask_target

    rng = np.random.default_rng(3)
    mask = np.zeros((512, 512), np.uint8)
    for _ in range(12):
        cx, cy = rng.integers(40, 470, 2)
        mask[cy - 30 : cy + 30, cx - 10 : cx + 12] = 255
    rgb = np.zeros((512, 512, 3), np.uint8)
    rgb[..., 0] = mask
    item = LabelledImage("m", rgb, np.zeros((0, 4)), np.zeros((0, 4)), mask)
    for _ in range(8):
        img, _, _, m = random_sample(item, 256, rng)
        if m.std() == 0:
            continue
        assert np.corrcoef(img[0].ravel(), m.ravel())[0, 1] > 0.9
        target, w = mask_target(m, 256)
        assert w == 1.0 and target.shape == (1, 64, 64)
        assert target.mean() == pytest.approx(m.mean(), abs=1e-3)
    assert mask_target(None, 256)[1] == 0.0


def test_centre_point_targets():
    boxes = np.array([[40, 40, 104, 88.0]])
    ignore = np.array([[200, 200, 240, 240.0]])
    heat, weight, box, box_w = encode_targets(boxes, ignore, 256)
    g = 256 // STRIDE
    assert heat.shape == (1, g, g) and box.shape == (4, g, g)
    cy, cx = np.unravel_index(np.argmax(heat[0]), (g, g))
    assert heat[0, cy, cx] == 1.0 and (cx, cy) == (72 // STRIDE, 64 // STRIDE)
    # the centre cell's distances decode back to the box
    c = (np.array([cx, cy]) + 0.5) * STRIDE
    d = np.exp(box[:, cy, cx]) * 16.0
    np.testing.assert_allclose([c[0] - d[0], c[1] - d[1], c[0] + d[2], c[1] + d[3]], boxes[0])
    assert weight[0, 205 // STRIDE, 205 // STRIDE] == 0.0  # ignore region
    assert weight[0, 5, 5] == 1.0 and box_w[0, 0, 0] == 0.0


def test_random_sample_keeps_boxes_in_the_crop(tiny_sim, tmp_path):
    write_yolo_dataset(iter(tiny_sim), tmp_path, EarParams(tiling="grid"))
    item = load_folder(tmp_path)[0]
    rng = np.random.default_rng(0)
    for _ in range(5):
        img, boxes, ign, mask = random_sample(item, 256, rng)
        assert img.shape == (3, 256, 256) and img.dtype == np.float32
        assert mask.shape == (256, 256) and 0.0 <= mask.min() and mask.max() <= 1.0
        assert 0.0 <= img.min() and img.max() <= 1.0
        for b in (boxes, ign):
            assert (b >= 0).all() and (b <= 256).all()
            assert (b[:, 2] >= b[:, 0]).all() and (b[:, 3] >= b[:, 1]).all()
