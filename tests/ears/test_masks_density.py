"""Box masks (GrabCut / Otsu), the rejection rule, junction fill, count correction, density,
and the whole capture (ears_capture) on a synthetic canopy."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from phenofuse.ears import (
    EarParams,
    assemble_masks,
    ear_density,
    ears_capture,
    fill_junction,
    footprint_m2,
    make_tiles,
    segment_box,
)
from phenofuse.ears.segment import BoxMask, mask_quality, rejection_reason

EAR = (200, 180, 60)  # yellowish ear (RGB)
LEAF = (40, 110, 30)


def canopy(shape, seed=0):
    """Noisy green leaf background with darker streaks (uint8 RGB)."""
    rng = np.random.default_rng(seed)
    img = np.empty((*shape, 3), np.float32)
    img[:] = LEAF
    img += rng.normal(0, 8, img.shape)
    for _ in range(shape[0] * shape[1] // 20000):
        p = rng.uniform(0, shape[1]), rng.uniform(0, shape[0])
        q = p[0] + rng.uniform(-150, 150), p[1] + rng.uniform(-150, 150)
        cv2.line(img, tuple(map(int, p)), tuple(map(int, q)), (20, 70, 15), 3)
    return img


def draw_ear(img, mask, centre, axes, angle):
    cv2.ellipse(img, centre, axes, angle, 0, 360, EAR, -1)
    cv2.ellipse(mask, centre, axes, angle, 0, 360, 1, -1)


def finish(img):
    return np.clip(img, 0, 255).astype(np.uint8)


def iou(a, b):
    return (a & b).sum() / (a | b).sum()


@pytest.mark.parametrize("method", ["grabcut", "otsu"])
def test_segment_box_recovers_an_ear(method):
    img = canopy((300, 300))
    truth = np.zeros((300, 300), np.uint8)
    draw_ear(img, truth, (150, 150), (45, 16), 30)
    img = finish(img)
    ys, xs = np.nonzero(truth)
    box = np.array([xs.min() - 4, ys.min() - 4, xs.max() + 5, ys.max() + 5, 0.9], float)
    p = EarParams(segment_method=method, segment_channel="lab_b")
    bm = segment_box(img, box, p)
    full = np.zeros((300, 300), bool)
    full[bm.y0 : bm.y0 + bm.mask.shape[0], bm.x0 : bm.x0 + bm.mask.shape[1]] = bm.mask
    assert bm.accepted, bm.quality
    # ellipse edges are antialiased-free here; 0.85 leaves room for the 1-px boundary
    assert iou(full, truth.astype(bool)) > 0.85


def test_leaf_in_a_box_is_rejected():
    """Thesis Fig. 20: the box holds no ear and the mask picks the leaf crossing it."""
    rng = np.random.default_rng(1)
    img = np.empty((200, 200, 3), np.float32)
    img[:] = (110, 85, 60)  # soil
    img += rng.normal(0, 6, img.shape)
    cv2.line(img, (40, 160), (160, 40), (60, 160, 40), 9)  # a leaf strip across the box
    img = finish(img)
    box = np.array([60, 60, 140, 140, 0.6])
    # GrabCut learns the leaf as background from the margin it continues into: no mask
    grabcut = EarParams(segment_method="grabcut")
    bm = segment_box(img, box, grabcut)
    assert not bm.accepted and bm.reason in ("empty", "fill_low", "thin"), bm.quality
    # Otsu (no context, the default without a mask model) does pick the leaf, and the
    # thinness rule rejects it
    for p in (EarParams(), EarParams(segment_method="otsu", segment_channel="exg_inv")):
        bm = segment_box(img, box, p)
        assert bm.reason == "thin", (p.segment_channel, bm.quality)
    # with an ear in the box as well, the mask is the ear
    img2 = img.astype(np.float32)
    truth = np.zeros((200, 200), np.uint8)
    draw_ear(img2, truth, (100, 100), (30, 14), 120)
    bm = segment_box(finish(img2), box, grabcut)
    assert bm.accepted, bm.quality
    full = np.zeros((200, 200), bool)
    full[bm.y0 : bm.y0 + bm.mask.shape[0], bm.x0 : bm.x0 + bm.mask.shape[1]] = bm.mask
    assert iou(full, truth.astype(bool)) > 0.8


def test_model_probability_masks_and_the_rejection_rule():
    """With the detector's ear probability the mask is the box's pixels at or above
    ``mask_threshold``; only the fill rules apply to it."""
    truth = np.zeros((200, 200), np.uint8)
    draw_ear(np.zeros((200, 200, 3), np.float32), truth, (100, 100), (30, 14), 120)
    prob = cv2.GaussianBlur(truth.astype(np.float32), (0, 0), 2.0)
    img = np.zeros((200, 200, 3), np.uint8)  # the pixels are not looked at
    box = np.array([60, 60, 140, 140, 0.6])
    half = EarParams(mask_threshold=0.5)  # the 0.5 contour of the blurred ear is its edge
    bm = segment_box(img, box, half, prob=prob)
    assert bm.accepted, bm.quality
    full = np.zeros((200, 200), bool)
    full[bm.y0 : bm.y0 + bm.mask.shape[0], bm.x0 : bm.x0 + bm.mask.shape[1]] = bm.mask
    assert iou(full, truth.astype(bool)) > 0.9
    # the shape rules are for class-agnostic masks: a thin strip of ear probability is kept,
    # a box the model sees (almost) no ear in is rejected
    strip = np.zeros((200, 200), np.uint8)
    cv2.line(strip, (40, 160), (160, 40), 1, 9)
    assert segment_box(img, box, EarParams(), prob=strip.astype(np.float32)).accepted
    speck = np.zeros((200, 200), np.float32)
    speck[98:103, 98:103] = 1.0
    assert segment_box(img, box, EarParams(), prob=speck).reason == "fill_low"
    # two ears in one box: both kept (Otsu keeps the largest part only)
    two = prob.copy()
    two[62:70, 62:70] = 1.0
    both = segment_box(img, box, half, prob=two)
    assert both.mask.sum() >= bm.mask.sum() + 60
    # a stricter threshold shrinks the mask
    tight = segment_box(img, box, EarParams(mask_threshold=0.9), prob=prob)
    assert tight.mask.sum() < bm.mask.sum()
    # 'model' without a probability map: a clear error; 'otsu' ignores a given map
    from phenofuse.ears import segment_boxes

    with pytest.raises(ValueError, match="segment_method = 'model'"):
        segment_boxes(img, box[None], EarParams(segment_method="model"))
    otsu = segment_boxes(img, box[None], EarParams(segment_method="otsu"), prob=prob)[0]
    assert otsu.reason != "" or not np.array_equal(otsu.mask, bm.mask)


def test_model_masks_need_a_model_with_a_mask_output(blob_detector):
    from phenofuse.ears import EarModelError, ears_capture

    img = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(EarModelError, match="ear_mask"):
        ears_capture(
            img, blob_detector(), EarParams(segment_method="model"), hfov_deg=44.3, vfov_deg=33.6
        )


def test_rejection_rule_on_shapes():
    p = EarParams()
    h, w = 60, 40
    yy, xx = np.mgrid[:h, :w]
    ellipse = ((xx - 19.5) / 18) ** 2 + ((yy - 29.5) / 28) ** 2 <= 1
    assert rejection_reason(mask_quality(ellipse), p) == ""
    strip = np.abs((xx - 19.5) * 1.5 - (yy - 29.5)) < 5  # thin diagonal leaf, fill 0.16
    assert rejection_reason(mask_quality(strip), p) == "thin"
    assert rejection_reason(mask_quality(np.ones((h, w), bool)), p) == "fill_high"
    speck = ((xx - 20) ** 2 + (yy - 30) ** 2) < 25
    assert rejection_reason(mask_quality(speck), p) == "fill_low"
    side = (xx < 10) & (yy >= 5) & (yy < 55)  # a blob beside the box centre
    q = mask_quality(side)
    assert rejection_reason(q, p) == "off_centre" and q.centroid_offset > 0.4
    frame = np.ones((h, w), bool)
    frame[8:52, 10:30] = False  # everything but the centre: background, not an ear
    frame[:8, 12:28] = False
    assert rejection_reason(mask_quality(frame), p) == "border"
    assert rejection_reason(mask_quality(np.zeros((h, w), bool)), p) == "empty"


def test_junction_fill_joins_close_parts_only():
    tiles = make_tiles((100, 200), EarParams(tiling="grid", tile_grid=[2, 1], tile_resize=None))
    m = np.zeros((100, 200), bool)
    m[10:20, 80:97] = True  # ear part left of x = 100, 3 px short of it
    m[10:20, 104:120] = True  # right part: 7 px gap in all
    m[50:60, 80:95] = True  # 5 px short
    m[50:60, 106:120] = True  # 11 px gap: too far
    m[80:90, 90:99] = True  # one side only
    out, n = fill_junction(m, tiles, 10)
    assert out[10:20, 97:104].all() and n == 7 * 10
    assert not out[50:60, 95:106].any()
    assert (out[80:90] == m[80:90]).all()
    # a horizontal junction: transposed case
    tiles_v = make_tiles((200, 100), EarParams(tiling="grid", tile_grid=[1, 2], tile_resize=None))
    out_t, n_t = fill_junction(m.T.copy(), tiles_v, 10)
    assert n_t == n and (out_t == out.T).all()


def test_count_correction_for_a_cut_ear():
    p = EarParams(tiling="grid", tile_grid=[2, 1], tile_resize=None)
    tiles = make_tiles((100, 200), p)
    left = np.ones((10, 15), bool)
    masks = [
        BoxMask(85, 10, left, mask_quality(left), ""),  # 85..99, touches the junction
        BoxMask(104, 10, left, mask_quality(left), ""),  # 104..118: 4 px gap
        BoxMask(20, 60, left, mask_quality(left), ""),  # a whole ear in tile 0
        BoxMask(150, 60, left, mask_quality(left), "thin"),  # rejected: no pixels
    ]
    asm = assemble_masks((100, 200), masks, [0, 1, 0, 1], tiles, 10)
    assert asm.tile_objects == (2, 1) and asm.n_objects == 2 and asm.excess_parts == 1
    assert asm.labels.max() == 2 and not asm.mask[60:70, 150:165].any()
    no_fill = assemble_masks((100, 200), masks, [0, 1, 0, 1], tiles, 0)
    assert no_fill.excess_parts == 0


def test_footprint_and_density():
    # Eq. 9 at 1.55 m with the thesis RGB camera (HFOV 44.3, VFOV 33.6 degrees)
    fp = footprint_m2(1.55, 44.3, 33.6)
    assert fp == pytest.approx(
        4 * 1.55**2 * math.tan(math.radians(22.15)) * math.tan(math.radians(16.8))
    )
    assert fp == pytest.approx(1.1811, abs=1e-4)
    p = EarParams()
    mask = np.zeros((100, 100), bool)
    mask[20:40, 20:40] = True
    depth = np.full((50, 50), 2.0, np.float32)  # half resolution, soil at 2 m
    depth[10:20, 10:20] = 1.5  # the ear pixels
    depth[10, 10] = np.nan
    d = ear_density(300, mask, p, depth, hfov_deg=44.3, vfov_deg=33.6)
    assert d.source == "stereo" and d.ear_top_depth_m == 1.5 and d.n_depth_pixels == 99
    assert d.distance_m == pytest.approx(1.55) and d.density_m2 == pytest.approx(300 / fp)
    d0 = ear_density(300, mask, p, None, hfov_deg=44.3, vfov_deg=33.6)
    assert d0.qc == ("ear_distance_default:no_stereo",) and d0.distance_m == 1.55
    few = ear_density(300, mask, p, np.full((50, 50), np.nan), hfov_deg=44.3, vfov_deg=33.6)
    assert few.qc == ("ear_distance_default:few_ear_depths",) and few.source == "default"


def test_ears_capture_on_a_synthetic_2560_x_2048_canopy(blob_detector):
    """Ears on a canopy, five of them cut by the tile junctions: the corrected count is the
    number of ears, the mask matches the drawn ears, the density uses the stereo depth."""
    rng = np.random.default_rng(3)
    img = canopy((2048, 2560), seed=3)
    truth = np.zeros((2048, 2560), np.uint8)
    centres = [(1280, 400), (1275, 1500), (700, 1024), (2000, 1030), (1600, 1020)]
    while len(centres) < 40:
        c = (int(rng.uniform(60, 2500)), int(rng.uniform(60, 1990)))
        if (
            abs(c[0] - 1280) > 70
            and abs(c[1] - 1024) > 70
            and all(np.hypot(c[0] - a, c[1] - b) > 130 for a, b in centres)
        ):
            centres.append(c)
    for c in centres:
        draw_ear(
            img,
            truth,
            c,
            (int(rng.uniform(35, 50)), int(rng.uniform(13, 18))),
            float(rng.uniform(0, 180)),
        )
    img = finish(img)
    depth = np.full((1024, 1280), 1.9, np.float32)
    small = cv2.resize(truth, (1280, 1024), interpolation=cv2.INTER_NEAREST) > 0
    depth[small] = 1.45
    p = EarParams(tiling="grid", segment_channel="lab_b")  # the thesis' quarters
    res = ears_capture(img, blob_detector(p), p, depth, hfov_deg=44.3, vfov_deg=33.6)
    # the blob detector sees the yellow ears in the red channel (200 vs 40)
    assert res.count == 40 + 5  # five ears cut by a junction are two boxes each
    assert res.corrected_count == 40 and res.n_objects == 40
    assert res.accepted.all(), [r for r in res.mask_reasons if r]
    assert iou(res.mask, truth.astype(bool)) > 0.85
    assert res.density.source == "stereo" and res.density.distance_m == pytest.approx(1.5)
    assert res.density.density_m2 == pytest.approx(40 / footprint_m2(1.5, 44.3, 33.6))
    s = res.summary()
    assert s["corrected_count"] == 40 and len(s["boxes"]) == 45
    # the forced quarters at this depth (10th percentile 1.9 m: 0.61 mm per pixel) would
    # bring ears to a real detector at 0.42 x its training scale: flagged
    assert s["qc"] == ["ear_tiling_misscaled:grid:0.42:stereo"]
    assert s["tiling"]["mode"] == "grid" and s["tiling"]["grid"] == [2, 2]


def test_grabcut_in_a_dense_cluster_uses_neighbour_boxes():
    """Neighbouring ears inside a box's margin must not teach the background model the ear
    colour: with the other boxes as probable foreground, every ear of a tight cluster gets
    its mask."""
    from phenofuse.ears import segment_boxes

    img = canopy((300, 300), seed=5)
    truth = np.zeros((300, 300), np.uint8)
    centres = [(100, 150), (150, 150), (200, 150), (150, 95), (150, 205)]
    for c in centres:
        draw_ear(img, truth, c, (16, 24), 0)
    img = finish(img)
    boxes = np.array([[x - 18, y - 26, x + 19, y + 27, 0.9] for x, y in centres], float)
    res = segment_boxes(img, boxes, EarParams(segment_method="grabcut"))
    assert all(b.accepted for b in res), [b.reason for b in res]
    full = np.zeros((300, 300), bool)
    for b in res:
        full[b.y0 : b.y0 + b.mask.shape[0], b.x0 : b.x0 + b.mask.shape[1]] |= b.mask
    assert iou(full, truth.astype(bool)) > 0.8


def test_resolution_check_refuses_images_too_coarse_for_the_model():
    """Quarter-size thesis captures (640 px over 44.3°) sample 1.78 mm at 1.4 m: the bundled
    model reports 37-77 false ears on ear-free canopies there (docs/models/ears.md), so the
    stage refuses them; half size (0.89 mm) and full size run."""
    from phenofuse.ears.density import ground_sampling_mm, resolution_check

    assert ground_sampling_mm(2560, 44.3, 1.4) == pytest.approx(0.4456, abs=1e-3)
    p = EarParams()
    assert p.max_ground_sampling_mm == 1.0
    depth = np.full((64, 80), 1.4)
    depth[:10] = np.nan  # holes are ignored
    depth[10:12] = 9.0  # outside depth_range_m: ignored
    gsd, d, msg = resolution_check(1280, 44.3, p, depth)
    assert msg is None and d == pytest.approx(1.4) and gsd == pytest.approx(0.891, abs=1e-3)
    gsd, d, msg = resolution_check(640, 44.3, p, depth)
    assert gsd == pytest.approx(1.781, abs=1e-3)
    assert "1.78 mm per pixel at 1.40 m" in msg and "max_ground_sampling_mm = 1" in msg
    # no usable depth: the configured distance (1.5 m)
    _, d, _ = resolution_check(640, 44.3, p, np.full((8, 8), np.nan))
    assert d == p.default_ear_distance_m
    # the limit can be lifted for a model trained at that scale
    assert resolution_check(640, 44.3, EarParams(max_ground_sampling_mm=None), depth)[2] is None
