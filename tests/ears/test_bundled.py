"""The bundled ear model (EarNet, ONNX) against ground truth.

Simulator: two full-resolution captures on seeds never rendered for training or validation
(training 1000-1059, validation 5000-5007), one at flowering in clear sky (awnless), one at
grain filling under overcast (awned), through the whole ear stage (thesis tiles, NMS, masks,
junction fill, count correction, Eq. 9 with the true depth standing in for stereo).

The bounds are REGRESSION FLOORS set from what model version 2 measured (version 3 is above
them) (docs/models/ears.md), with a margin for numerical differences between machines; they
are NOT the bars of issue #7 (box F1 >= 0.93, count and density error <= 5 %, mask F1 >=
0.86), which this model does not reach: version 3 measures box F1 0.78 / 0.52, count error
-4.5 % / -24 %, density error -16 % / -31 %, mask F1 0.50 (Otsu masks). A better model must
raise these floors. A vegetative canopy (no ears) must give (almost) no ears: version 1,
trained without ear-free images, reported ~200.

Real: ``gwhd2021_sample`` is evaluation-only (never trained, tuned or selected on): measured
F1 0.795 (version 2: 0.811), AP@0.5 0.76; floor 0.77.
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
    assert simulated["overall"]["f1"] >= 0.58, simulated["images"]  # measured 0.648 (v2 0.634)
    assert flowering["f1"] >= 0.72  # measured 0.783
    assert abs(flowering["count_error"]) <= 0.10  # measured -4.5 %
    assert abs(filling["count_error"]) <= 0.33  # measured -24 % (awned, overcast)


def test_simulated_masks_and_density(simulated):
    assert simulated["overall"]["mask_f1"] >= 0.45  # measured 0.50 (Otsu on L; GrabCut 0.20)
    for r in simulated["images"]:
        assert r["distance_source"] == "stereo"
        assert abs(r["density_error"]) <= 0.40, r  # measured -16 % / -31 %


def test_vegetative_canopy_has_no_ears(detector):
    cond = [{"stage_bbch": 32.0, "cloudiness": 0.0, "awns": False, "seed": 9200}]
    (im,) = simulated_ear_images(cond, resolution_scale=1.0)
    res = ears_capture(
        im.rgb, detector, EarParams(threads=2), hfov_deg=44.3, vfov_deg=33.6, bit_depth=12
    )
    assert len(im.boxes) == 0
    assert res.corrected_count <= 5  # measured 0 (BBCH 45 overcast: 2)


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
    assert res["overall"]["f1"] >= 0.77, res["overall"]  # measured 0.795 (v2 0.811)
