"""The bundled ear model (EarNet, ONNX) against ground truth.

Simulator: two full-resolution captures on seeds never rendered for training or validation
(training 1000-1059, validation 5000-5007), one at flowering in clear sky (awnless), one at
grain filling under overcast (awned), through the whole ear stage (thesis tiles, NMS, masks,
junction fill, count correction, Eq. 9 with the true depth standing in for stereo).

The bounds are REGRESSION FLOORS set from what model version 5 measured
(docs/models/ears.md), with a margin for numerical differences between machines; they are
NOT the bars of issue #7 (box F1 >= 0.93, count and density error <= 5 %, mask F1 >= 0.86),
which this model does not reach: version 5 measures box F1 0.87 / 0.72, count error
-7.7 % / -21 %, density error -18 % / -28 %, mask F1 0.75 (its own mask output; version 4
with Otsu masks: 0.83 / 0.71, -0.6 % / -24 %, -15 % / -29 %, 0.47). The simulated
labels box the spike without its awns, as GWHD does (session 4; before, the awns were in
the box and awned F1 read 0.52 for version 3). A better model must raise these floors. A
vegetative canopy (no ears) must give (almost) no ears: version 1, trained without
ear-free images, reported ~200.

Real: ``gwhd2021_sample`` is evaluation-only (never trained, tuned or selected on): measured
F1 0.748, AP@0.5 0.73 (version 4: 0.805 / 0.79; the floor moved down with the model, which
its pre-set decision rule shipped on validation data: docs/models/ears.md); floor 0.72.
"""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.ears import EarParams, ears_capture, make_detector
from phenofuse.ears.batch import evaluate_folder
from phenofuse.ears.simdata import evaluate_simulated, simulated_ear_images
from phenofuse.params.ears import BUNDLED_MODEL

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


def test_bundled_model_ships_and_is_small(detector):
    assert BUNDLED_MODEL.is_file()
    assert BUNDLED_MODEL.stat().st_size < 8e6  # a few MB in the repository
    # version 5 carries the ear-mask output the default segment_method ('auto') uses
    assert detector.has_mask
    assert detector.session.get_modelmeta().custom_metadata_map["version"] == "5"


@pytest.mark.slow
def test_simulated_boxes_and_counts(simulated):
    flowering, filling = simulated["images"]
    assert simulated["overall"]["f1"] >= 0.76, simulated["images"]  # measured 0.793 (v4 0.768)
    assert flowering["f1"] >= 0.83  # measured 0.868 (v4 0.828)
    assert filling["f1"] >= 0.68  # measured 0.718 (awned, overcast; v4 0.707)
    assert abs(flowering["count_error"]) <= 0.11  # measured -7.7 % (v4 -0.6 %)
    assert abs(filling["count_error"]) <= 0.26  # measured -21 % (v4 -24 %)


@pytest.mark.slow
def test_simulated_masks_and_density(simulated):
    assert simulated["overall"]["mask_f1"] >= 0.71  # measured 0.75 (v4, Otsu on L: 0.47)
    for r in simulated["images"]:
        assert r["distance_source"] == "stereo"
        assert abs(r["density_error"]) <= 0.33, r  # measured -18 % / -28 %


@pytest.mark.slow
def test_vegetative_canopy_has_no_ears(detector):
    cond = [{"stage_bbch": 32.0, "cloudiness": 0.0, "awns": False, "seed": 9200}]
    (im,) = simulated_ear_images(cond, resolution_scale=1.0)
    res = ears_capture(
        im.rgb, detector, EarParams(threads=2), hfov_deg=44.3, vfov_deg=33.6, bit_depth=12
    )
    assert len(im.boxes) == 0
    assert res.corrected_count <= 5  # measured 1 (held-out BBCH 32 / 45 seeds 9102-9103: 1 / 0)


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
    assert res["overall"]["f1"] >= 0.72, res["overall"]  # measured 0.748 (v4 0.805)
