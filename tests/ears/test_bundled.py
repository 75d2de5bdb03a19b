"""The bundled ear model (EarNet, ONNX) against ground truth.

Simulator: two full-resolution captures on seeds never rendered for training or validation
(training 1000-1059, validation 5000-5007), one at flowering in clear sky (awnless), one at
grain filling under overcast (awned), through the whole ear stage (thesis tiles, NMS, masks,
junction fill, count correction, Eq. 9 with the true depth standing in for stereo).

The bounds are REGRESSION FLOORS set from what model version 1 measures (docs/models/ears.md),
with a margin for numerical differences between machines; they are NOT the bars of issue #7
(box F1 >= 0.93, count and density error <= 5 %, mask F1 >= 0.86), which this model does not
reach: measured box F1 0.81 / 0.50, count error -1.3 % / -15 %, density error -10 % / -24 %,
mask F1 0.23. A better model must raise these floors.

Real: ``gwhd2021_sample`` is evaluation-only (never trained, tuned or selected on): measured
F1 0.753 (58 TP, 19 FP, 19 FN of 77 heads), AP@0.5 0.71; floor 0.70.
"""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.ears import EarParams, ears_capture, make_detector
from phenofuse.ears.batch import evaluate_folder
from phenofuse.ears.params import BUNDLED_MODEL
from phenofuse.ears.simdata import evaluate_simulated, simulated_ear_images

HELD_OUT = [
    {"stage_bbch": 65.0, "cloudiness": 0.0, "awns": False, "seed": 9100},
    {"stage_bbch": 80.0, "cloudiness": 0.95, "awns": True, "seed": 9101},
]


@pytest.fixture(scope="module")
def detector():
    return make_detector(EarParams(threads=2))


@pytest.fixture(scope="module")
def simulated(detector):
    images = list(simulated_ear_images(HELD_OUT, resolution_scale=1.0))
    return evaluate_simulated(
        images, detector, EarParams(threads=2), depth=[im.depth for im in images]
    )


def test_bundled_model_ships_and_is_small():
    assert BUNDLED_MODEL.is_file()
    assert BUNDLED_MODEL.stat().st_size < 8e6  # a few MB in the repository


def test_simulated_boxes_and_counts(simulated):
    flowering, filling = simulated["images"]
    assert simulated["overall"]["f1"] >= 0.60, simulated["images"]  # measured 0.65
    assert flowering["f1"] >= 0.75  # measured 0.81
    assert abs(flowering["count_error"]) <= 0.05  # measured -1.3 %
    assert abs(filling["count_error"]) <= 0.22  # measured -15 % (awned, overcast)


def test_simulated_masks_and_density(simulated):
    assert simulated["overall"]["mask_f1"] >= 0.18  # measured 0.23 (GrabCut, most rejected)
    for r in simulated["images"]:
        assert r["distance_source"] == "stereo"
        assert abs(r["density_error"]) <= 0.32, r  # measured -10 % / -24 %


def test_image_without_ears_gives_zero(detector):
    soil = np.full((2048, 2560, 3), (96, 72, 54), np.uint8)  # bare loam, flat
    res = ears_capture(soil, detector, EarParams(threads=2), hfov_deg=44.3, vfov_deg=33.6)
    assert res.corrected_count == 0 and not res.mask.any()


def test_gwhd2021_evaluation_only(detector, shared_data):
    folder = shared_data / "gwhd2021_sample"
    res = evaluate_folder(
        folder, folder / "labels.csv", "gwhd", detector, EarParams(threads=2, tiling="none")
    )
    assert res["overall"]["n_truth"] == 77
    assert res["overall"]["f1"] >= 0.70, res["overall"]  # measured 0.753
