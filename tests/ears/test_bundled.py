"""The bundled ear model (EarNet, ONNX) against ground truth.

Simulator: two full-resolution captures on seeds never rendered for training or validation
(training 1000-1059, validation 5000-5007), one at flowering in clear sky (awnless), one at
grain filling under overcast (awned), through the whole ear stage (the default ``auto``
tiles: 2 x 2 overlapping at the stereo ear layer, NMS, masks, Eq. 9 with the true depth
standing in for stereo).

The bounds are REGRESSION FLOORS set from what model version 5 measured
(docs/models/ears.md), with a margin for numerical differences between machines; they are
NOT the bars of issue #7 (box F1 >= 0.93, count and density error <= 5 %, mask F1 >= 0.86),
which this model does not reach: version 5 measures box F1 0.87 / 0.72, count error
-7.7 % / -21 %, density error -18 % / -28 %, mask F1 0.75 (its own mask output; version 4
with Otsu masks: 0.83 / 0.71, -0.6 % / -24 %, -15 % / -29 %, 0.47), all with the thesis'
grid; with the ``auto`` tiling (default since) box F1 0.91 / 0.81, count error -4.5 % /
-24 %, density error -16 % / -31 %, mask F1 0.74: the floors stay. The simulated
labels box the spike without its awns, as GWHD does (session 4; before, the awns were in
the box and awned F1 read 0.52 for version 3). A better model must raise these floors. A
vegetative canopy (no ears) must give (almost) no ears: version 1, trained without
ear-free images, reported ~200.

Real: ``gwhd2021_sample`` is evaluation-only (never trained, tuned or selected on; the
``auto`` tiling rule was fixed on the training scale, the GWHD 2020 sample and the simulator
before it was run on these images, docs/methods/ears.md#tiling). With the default tiling
(``auto``: the whole 1024 x 1024 image at 0.85 x, padded) the bundled model measures F1 0.848,
counts 9 / 13 / 23 / 15 / 14 against 9 / 16 / 23 / 15 / 14 labels; the best explicit tiling
(``none``, the image at 1 x) 0.748 with 9 / 14 / 23 / 18 / 14; the thesis' ``grid`` (ears
enlarged 2 x) 0.331 with 9 / 4 / 15 / 3 / 13. The issue's per-image count bar (15 %) holds on
four of the five images: ``0b7c6d1d`` (16 heads) gets 13 (-19 %); its floor is 20 %.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from phenofuse.ears import EarParams, ears_capture, make_detector
from phenofuse.ears.batch import evaluate_folder
from phenofuse.ears.datasets import read_gwhd_csv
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
    # measured with auto tiles (with the thesis grid in brackets)
    assert simulated["overall"]["f1"] >= 0.76, simulated["images"]  # 0.863 (0.793)
    assert flowering["f1"] >= 0.83  # 0.911 (0.868; v4 0.828)
    assert filling["f1"] >= 0.68  # 0.813 (0.718; awned, overcast; v4 0.707)
    assert abs(flowering["count_error"]) <= 0.11  # -4.5 % (-7.7 %; v4 -0.6 %)
    assert abs(filling["count_error"]) <= 0.26  # -23.5 % (-21 %; v4 -24 %)


@pytest.mark.slow
def test_simulated_masks_and_density(simulated):
    assert simulated["overall"]["mask_f1"] >= 0.71  # 0.736 (grid 0.75; v4, Otsu: 0.47)
    for r in simulated["images"]:
        assert r["distance_source"] == "stereo"
        assert abs(r["density_error"]) <= 0.33, r  # -16 % / -30.5 % (grid -18 % / -27 %)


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


def _count_errors(res: dict) -> dict[str, float]:
    return {
        name[:8]: (r["n_pred"] - r["n_truth"]) / r["n_truth"] for name, r in res["images"].items()
    }


def test_gwhd2021_evaluation_only(detector, shared_data):
    """Default settings on the evaluation-only GWHD 2021 images: F1 at least the best
    explicit tiling's, counts near the labels, no tiling warning."""
    folder = shared_data / "gwhd2021_sample"
    res = evaluate_folder(folder, folder / "labels.csv", "gwhd", detector, EarParams(threads=2))
    o = res["overall"]
    assert o["n_truth"] == 77
    assert o["f1"] >= 0.72, o  # measured 0.848 (tiling none: 0.748; version 4, none: 0.805)
    assert {t["mode"] for t in res["tiling"].values()} == {"none"} and res["warnings"] == []
    err = _count_errors(res)
    assert abs(o["n_pred"] - o["n_truth"]) / o["n_truth"] <= 0.15, err  # measured -3.9 %
    assert sum(abs(e) <= 0.15 for e in err.values()) >= 4, err  # 0 / -19 / 0 / 0 / 0 %
    assert max(abs(e) for e in err.values()) <= 0.20, err
    none = evaluate_folder(
        folder, folder / "labels.csv", "gwhd", detector, EarParams(threads=2, tiling="none")
    )
    assert o["f1"] >= none["overall"]["f1"], (o, none["overall"])  # 0.848 vs 0.748
    assert none["warnings"] == []  # 1 x is within the usable band


def _gwhd_campaign(root, shared_data, names, ears_table: str = "") -> Path:
    """An RGB-only campaign (no stereo, one 1024 x 1024 camera) of GWHD 2021 images."""
    import tifffile

    from phenofuse.ears.batch import read_rgb

    (root / "images").mkdir(parents=True)
    rows = ["capture_id,plot_id,time,kind,rgb_left"]
    for i, name in enumerate(names):
        tifffile.imwrite(root / "images" / f"G{i + 1}.tif", read_rgb(shared_data / name))
        rows.append(f"G{i + 1},P1,2021-06-{i + 1:02d}T12:00:00+02:00,canopy,images/G{i + 1}.tif")
    (root / "captures.csv").write_text("\n".join(rows) + "\n")
    (root / "plots.csv").write_text(
        "plot_id,trial,block,treatment,sowing_date,variety\nP1,gwhd,1,none,2020-10-20,unknown\n"
    )
    # a narrow camera (15°: 0.38 mm per pixel at the default 1.5 m, within the resolution
    # guard); the tiling does not use it without stereo
    (root / "rig.toml").write_text(
        '[cameras.rgb_left]\nkind = "rgb"\nwidth = 1024\nheight = 1024\nbit_depth = 8\n'
        "hfov_deg = 15.0\nvfov_deg = 15.0\n"
    )
    (root / "campaign.toml").write_text(
        '[campaign]\nname = "gwhd2021"\n[site]\nlatitude = 48.8\nlongitude = 2.3\n'
        'elevation_m = 100\ntimezone = "Europe/Paris"\n[paths]\nrig = "rig.toml"\n'
        'captures = "captures.csv"\nplots = "plots.csv"\noutput = "results"\n' + ears_table
    )
    return root / "campaign.toml"


@pytest.mark.slow
def test_gwhd2021_rgb_only_campaign(shared_data, tmp_path):
    """The pipeline's ears step on an RGB-only rig uses the same rule as the CLI: the same
    counts as ``ears evaluate`` above, the tiling in the method string and ears.json; a
    forced grid gets the qc warning."""
    import json

    import pandas as pd

    from phenofuse.pipeline.runner import run_campaign

    folder = shared_data / "gwhd2021_sample"
    labels = read_gwhd_csv(folder / "labels.csv")
    names = sorted(labels)
    campaign = _gwhd_campaign(tmp_path / "auto", folder, names)
    summary = run_campaign(campaign, workers=1, progress=False, report=False)
    traits = pd.read_parquet(summary.output_dir / "traits.parquet")
    counts = traits[traits.trait == "ear_count"].set_index("capture_id")
    truth = {f"G{i + 1}": labels[n].count for i, n in enumerate(names)}
    err = {c: (counts.loc[c, "value"] - t) / t for c, t in truth.items()}
    assert sum(abs(e) <= 0.15 for e in err.values()) >= 4, err  # 0 / -19 / 0 / 0 / 0 %
    assert max(abs(e) for e in err.values()) <= 0.20, err
    assert abs(counts.value.sum() - sum(truth.values())) / sum(truth.values()) <= 0.15
    assert counts.method.str.contains("tiling=auto:none_1x1@0.85x0.85").all(), counts.method
    ears = json.loads((summary.output_dir / "captures" / "G1" / "ears.json").read_text())
    assert ears["tiling"]["requested"] == "auto" and ears["tiling"]["basis"] == "image_size"
    codes = {q["reason"] for r in summary.results for q in r.qc}
    assert "ear_tiling_misscaled" not in codes
    # the thesis' grid forced on these images: ears enlarged 2 x, flagged on the capture
    forced = _gwhd_campaign(tmp_path / "grid", folder, names[:1], '[ears]\ntiling = "grid"\n')
    summary = run_campaign(forced, workers=1, progress=False, report=False)
    (result,) = summary.results
    (q,) = [q for q in result.qc if q["reason"] == "ear_tiling_misscaled"]
    assert "2.00 x as large" in q["message"] and q["severity"] == "warning", q
