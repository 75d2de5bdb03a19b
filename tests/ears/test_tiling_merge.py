"""Tiling (thesis 2 x 2 quarters resized to 1024 x 1024; overlapping tiles), boxes mapped back
to the full image, WBF / NMS merging."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.ears import EarParams, detect_ears, make_tiles, merge_boxes, nms, wbf
from phenofuse.ears.metrics import box_iou
from phenofuse.ears.tiling import overlap_starts, tile_image, tile_to_image


def test_thesis_tiles_of_a_2560_x_2048_capture():
    tiles = make_tiles((2048, 2560, 3), EarParams(tiling="grid"))
    assert [(t.x0, t.y0, t.x1, t.y1) for t in tiles] == [
        (0, 0, 1280, 1024),
        (1280, 0, 2560, 1024),
        (0, 1024, 1280, 2048),
        (1280, 1024, 2560, 2048),
    ]
    assert all((t.out_width, t.out_height) == (1024, 1024) for t in tiles)
    assert tiles[0].scale_x == 1.25 and tiles[0].scale_y == 1.0
    assert tiles[3].inner == (True, True, False, False)
    img = np.zeros((2048, 2560, 3), np.uint8)
    assert tile_image(img, tiles[1]).shape == (1024, 1024, 3)
    # a box in tile pixels of the bottom-right quarter, back to image pixels
    b = tile_to_image(np.array([[100.0, 200.0, 300.0, 250.0, 0.7]]), tiles[3])
    np.testing.assert_allclose(b, [[1280 + 125, 1024 + 200, 1280 + 375, 1024 + 250, 0.7]])


def test_overlap_tiles_cover_the_image():
    assert overlap_starts(3000, 1280, 0.2) == [0, 1024, 1720]
    assert overlap_starts(800, 1280, 0.2) == [0]
    p = EarParams(tiling="overlap", tile_size=[1280, 1024], tile_overlap=0.2, tile_resize=None)
    tiles = make_tiles((2000, 3000), p)
    cover = np.zeros((2000, 3000), int)
    for t in tiles:
        cover[t.y0 : t.y1, t.x0 : t.x1] += 1
    assert overlap_starts(2000, 1024, 0.2) == [0, 819, 976]
    assert cover.min() >= 1 and len(tiles) == 3 * 3


def scene(shape, boxes):
    """Black image with red-channel rectangles at integer ``boxes`` (x0, y0, x1, y1)."""
    img = np.zeros((*shape, 3), np.uint8)
    for x0, y0, x1, y1 in boxes:
        img[y0:y1, x0:x1, 0] = 255
    return img


def test_detect_ears_thesis_tiles_maps_boxes_back(blob_detector):
    truth = np.array(
        [
            [100, 100, 160, 125],
            [2000, 300, 2060, 380],
            [700, 1500, 740, 1560],
            [2400, 1900, 2450, 1990],
        ]
    )
    img = scene((2048, 2560), truth)
    p = EarParams(tiling="grid")
    det = detect_ears(img, blob_detector(p), p)
    assert det.tile_counts == (1, 1, 1, 1)
    order = np.argsort(det.boxes[:, 0] + 10 * det.boxes[:, 1])
    got = det.boxes[order, :4]
    want = truth[np.argsort(truth[:, 0] + 10 * truth[:, 1])]
    # x is shrunk 1.25 x by the tile resize (area averaging blurs edges by <= 1 tile px):
    # boxes come back within 1.25 px in x and 1 px in y
    assert np.abs(got[:, [0, 2]] - want[:, [0, 2]]).max() <= 1.25
    assert np.abs(got[:, [1, 3]] - want[:, [1, 3]]).max() <= 1.0


def test_overlap_mode_counts_ears_on_tile_borders_once(blob_detector):
    # 3000 x 2000 image, tiles 1280 x 1024 at x 0, 1024, 1720 and y 0, 819, 976; ears sit
    # across tile edges (x 1024, 1280, 2304; y 976, 1024)
    truth = np.array(
        [
            [1250, 300, 1310, 330],
            [1000, 500, 1050, 560],
            [2290, 1000, 2330, 1060],
            [400, 960, 450, 1040],
            [2800, 1800, 2850, 1850],
        ]
    )
    img = scene((2000, 3000), truth)
    for method in ("nms", "wbf"):
        p = EarParams(tiling="overlap", tile_resize=None, merge_method=method)
        det = detect_ears(img, blob_detector(p), p)
        assert len(det.boxes) == len(truth), method
        iou = box_iou(det.boxes, truth)
        # native resolution: exact boxes (WBF works in float32 normalised coordinates: 1e-5)
        assert iou.max(axis=0).min() == pytest.approx(1.0, abs=1e-4), method


def test_nms_and_wbf_on_duplicates():
    boxes = np.array(
        [
            [10, 10, 50, 50, 0.9],
            [12, 10, 52, 50, 0.6],  # IoU 0.905 with the first
            [100, 100, 140, 130, 0.5],
            [30, 30, 70, 70, 0.8],  # IoU 0.14 with the first: kept
        ]
    )
    kept = nms(boxes, 0.5)
    np.testing.assert_array_equal(kept, boxes[[0, 3, 2]])
    assert len(nms(boxes, 0.5, max_det=2)) == 2
    fused = wbf(boxes, 200, 200, 0.55)
    assert len(fused) == 3
    # the fused box is the score-weighted mean of the pair; its score their mean
    pair = fused[np.argmin(np.abs(fused[:, 0] - 10.8))]
    np.testing.assert_allclose(pair[:4], (0.9 * boxes[0, :4] + 0.6 * boxes[1, :4]) / 1.5, atol=1e-3)
    assert pair[4] == pytest.approx(0.75, abs=1e-6)
    p = EarParams(merge_method="wbf", merge_iou_threshold=0.55)
    np.testing.assert_allclose(merge_boxes([boxes[:2], boxes[2:]], 200, 200, p), fused)
    assert merge_boxes(np.zeros((0, 5)), 10, 10, EarParams()).shape == (0, 5)
