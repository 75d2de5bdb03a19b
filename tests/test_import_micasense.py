"""``phenofuse import micasense`` on the real RedEdge captures of ``micasense_rededge_2017``
(MIT, (c) 2017 MicaSense), then ``phenofuse run``: the BRF of every band is the reflectance
that MicaSense's own radiance model and panel method give (their Tutorial 1/3: the panel's
mean radiance gives the irradiance E = π L_panel / ρ, a flight pixel's reflectance is
π L / E), pixel by pixel, on the flight capture (no panel in view).

The reference is :func:`phenofuse.io.micasense.radiance`, a transcription of upstream's
``Image.radiance`` checked against their test values in ``tests/io/test_micasense.py``; the
panel irradiance uses upstream's own panel polygons and is checked here against their value.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

from phenofuse.calibrate.response import polygon_mask
from phenofuse.config import CampaignConfig, PanelConfig, RigConfig
from phenofuse.geometry import plane_homography, rig_cameras
from phenofuse.io.importers import import_micasense
from phenofuse.io.micasense import (
    panel_irradiance,
    radiance,
    read_micasense_capture,
    undistort,
)
from phenofuse.register.rig import ALIGNED_INTERPOLATION

pytestmark = pytest.mark.slow

REFLECTANCE = "475=0.67,560=0.69,668=0.68,840=0.61,717=0.67"  # upstream's panel values
#: The issue's bar: BRF within 2 % of MicaSense's reflectance.
TOLERANCE = 0.02
#: Image-border strip left out of the pixel comparison: warps of the reference and of the
#: registration differ where one samples outside the other image.
BORDER_PX = 4
#: The reference is warped with the resampling the registration uses for its aligned images.
WARP_FLAGS = cv2.INTER_NEAREST if ALIGNED_INTERPOLATION == "nearest" else cv2.INTER_LINEAR


@pytest.fixture(scope="module")
def source(shared_data) -> Path:
    return shared_data / "micasense_rededge_2017"


@pytest.fixture(scope="module")
def imported(micasense_imported) -> tuple[Path, str]:
    return micasense_imported


def test_import_writes_a_valid_campaign(imported, source):
    out, printed = imported
    for name in ("campaign.toml", "rig.toml", "captures.csv", "plots.csv", "panel.toml", "dls.csv"):
        assert (out / name).is_file(), name
    assert "valid" in printed and "error" not in printed.split("not filled in")[0]
    rig = RigConfig.load(out / "rig.toml")
    assert rig.master == "ms840" and rig.bands() == ["ms475", "ms560", "ms668", "ms717", "ms840"]
    blue = rig.cameras["ms475"]
    assert (blue.width, blue.height, blue.bit_depth) == (1280, 960, 16)
    assert blue.fx == pytest.approx(1449.4, abs=0.1) and blue.principal_point == pytest.approx(
        (627.6, 479.9), abs=0.1
    )
    assert blue.band_nm == 475 and blue.bandwidth_nm == 20
    # c1 = 2^16 / (a1 FWHM), a1 = 1.4648541e-4 (Blue RadiometricCalibration)
    assert blue.response_coefficients == pytest.approx([2**16 / (0.00014648541280593884 * 20)])
    assert blue.black_level == "metadata" and blue.saturation_dn == 65520
    assert blue.vignetting_center_px == pytest.approx([676.703, 480.445], abs=1e-3)
    assert len(blue.vignetting_polynomial) == 6 and len(blue.row_gradient) == 2
    assert blue.distortion == pytest.approx(
        [
            -0.09679655532374383,
            0.14041893470790068,
            0.0002758383774216635,
            0.0006600729536460939,
            -0.022980842634993275,
        ]
    )  # OpenCV order k1 k2 p1 p2 k3
    with (out / "captures.csv").open() as f:
        rows = {r["capture_id"]: r for r in csv.DictReader(f)}
    assert rows["IMG_0000"]["kind"] == "panel" and rows["IMG_0001"]["kind"] == "canopy"
    assert rows["IMG_0001"]["gain_ms668"] == "2" and rows["IMG_0001"]["gain_ms840"] == "1"
    assert float(rows["IMG_0001"]["exposure_ms475"]) == pytest.approx(0.001395)
    assert rows["IMG_0001"]["time"] == "2017-10-19T20:42:10.200159+00:00"
    # the DLS records are written, not referenced: the panel capture of the date gives the
    # irradiance (dls_ils = "auto"; test_dls_ratio_scales_the_panel_brf says why)
    assert rows["IMG_0001"]["ils"] == "" and rows["IMG_0000"]["ils"] == ""
    for cid in ("IMG_0000", "IMG_0001"):
        assert (out / "ils" / f"{cid}.csv").is_file(), cid
    assert (out / rows["IMG_0001"]["ms840"]).resolve() == (source / "IMG_0001_4.tif").resolve()
    panel = PanelConfig.load(out / "panel.toml")
    assert panel.kind == "qr" and panel.qr_text == "RP02-1603036-SC"
    assert panel.targets["panel"].band_reflectance == {
        "475": 0.67,
        "560": 0.69,
        "668": 0.68,
        "717": 0.67,
        "840": 0.61,
    }
    cfg = CampaignConfig.load(out / "campaign.toml")
    assert cfg.site.latitude == pytest.approx(36.5761, abs=1e-3)
    assert cfg.site.elevation_m == pytest.approx(101.861)  # the panel capture, on the ground
    assert cfg.registration.default_distance_m == pytest.approx(174.527 - 101.861, abs=0.01)
    # what the metadata could not give is said
    flat = " ".join(printed.split())
    for words in (
        "RigRelatives",
        "DLS",
        "time zone",
        "plots: one per flight",
        "not a spectrometer",
    ):
        assert words in flat, words


@pytest.fixture(scope="module")
def ran(micasense_ran) -> Path:
    """The imported campaign (dls_ils = "auto": BRF from the panel capture), run
    (tests/conftest.py)."""
    return micasense_ran


@pytest.fixture(scope="module")
def ran_with_dls(source, tmp_path_factory, ddtm_runner) -> Path:
    """The same import with every DLS record referenced (dls_ils = "always"), run."""
    out = tmp_path_factory.mktemp("import_dls") / "rededge"
    rho = {float(k): float(v) for k, v in (p.split("=") for p in REFLECTANCE.split(","))}
    report = import_micasense(source, out, rho, dls_ils="always")
    assert report.ils_referenced == ["IMG_0000", "IMG_0001"]
    assert not [p for p in report.problems if p.severity == "error"], report.problems
    return ddtm_runner(out)


def _micasense_reflectance(source: Path) -> dict[str, tuple[np.ndarray, float]]:
    """Sensor -> (reflectance of the flight capture by MicaSense's model and panel method,
    in the band's own frame, NaN where the raw DN is saturated; the panel irradiance)."""
    with (source / "expected_values_upstream_tests.csv").open() as f:
        expected = {(r["quantity"], r["band_index"]): r["value"] for r in csv.DictReader(f)}
    out = {}
    panel, flight = (
        read_micasense_capture(source / "IMG_0000"),
        read_micasense_capture(source / "IMG_0001"),
    )
    for p, fl in zip(panel, flight, strict=True):
        band = str(p.metadata.band_index)
        polygon = np.array(json.loads(expected[("panel_corners_xy", band)]))
        mean_radiance = undistort(radiance(p.raw, p.metadata), p.metadata)[
            polygon_mask(p.raw.shape, polygon)
        ].mean()
        e = panel_irradiance(
            float(mean_radiance), float(expected[("panel_reflectance_used", band)])
        )
        assert e == pytest.approx(
            float(expected[("panel_irradiance_pi_L_over_rho_W_m2_nm", band)]), rel=1e-3
        )
        reflectance = radiance(fl.raw, fl.metadata) * np.float32(np.pi / e)
        reflectance[fl.raw >= 65520] = np.nan
        out[fl.metadata.sensor_name] = (reflectance, e)
    return out


def test_brf_equals_micasense_reflectance_per_band(ran, source):
    """Per band, over every pixel of the flight capture: BRF / MicaSense reflectance has its
    median within 2 % of 1 and 95 % of the pixels within 2 % (measured: a constant ratio per
    band, 0.997-1.001, the panel irradiance of the two panel samplings); the image medians
    (trait brf_<nm>) within 2 %; the band irradiance within 1 % of MicaSense's."""
    out = ran
    folder = out / "results" / "captures" / "IMG_0001"
    frame = json.loads((folder / "frame.json").read_text())
    brf = tifffile.imread(folder / "brf.tif")
    meta = json.loads((folder / ".steps" / "brf.json").read_text())["meta"]
    register = json.loads((folder / ".steps" / "register.json").read_text())["meta"]
    assert meta["irradiance_source"] == "panel"
    rig = RigConfig.load(out / "rig.toml")
    cams = rig_cameras(rig)
    x0, y0, x1, y1 = frame["crop"]
    shift = np.array([[1.0, 0, -x0], [0, 1.0, -y0], [0, 0, 1]])
    traits = {
        r["trait"]: float(r["value"])
        for r in csv.DictReader((out / "results" / "traits.csv").open())
        if r["capture_id"] == "IMG_0001" and r["organ"] == "image"
    }
    reference = _micasense_reflectance(source)
    assert frame["bands"] == sorted(reference, key=lambda n: rig.cameras[n].band_nm)
    for i, name in enumerate(frame["bands"]):
        ref, e = reference[name]
        if name == rig.master:
            H = np.eye(3)
        else:
            assert register["slaves"][name]["method"] == "ddtm"
            H = plane_homography(cams[name], cams[rig.master], register["distance_m"])
        warped = cv2.warpPerspective(
            ref, shift @ H, (x1 - x0, y1 - y0), flags=WARP_FLAGS, borderValue=np.nan
        )
        ratio = (brf[i] / warped)[BORDER_PX:-BORDER_PX, BORDER_PX:-BORDER_PX]
        ratio = ratio[np.isfinite(ratio)]
        assert ratio.size > 0.9 * brf[i].size, name
        assert np.median(ratio) == pytest.approx(1.0, abs=TOLERANCE), name
        assert np.percentile(np.abs(ratio - 1.0), 95) < TOLERANCE, name
        nm = rig.cameras[name].band_nm
        assert traits[f"brf_{nm:g}"] == pytest.approx(float(np.nanmedian(warped)), rel=TOLERANCE), (
            name
        )
        e_band = meta["e_band_w_m2"][name] / rig.cameras[name].bandwidth_nm
        assert e_band == pytest.approx(e, rel=0.01), name


def test_indices_use_the_rededge_bands(ran):
    """ndvi, ndre and cirededge on the RedEdge: NIR 840, red 668, red edge 717 nm."""
    import pandas as pd

    traits = pd.read_parquet(ran / "results" / "traits.parquet")
    flight = traits[(traits.capture_id == "IMG_0001") & (traits.organ == "image")]
    methods = dict(zip(flight.trait, flight.method, strict=False))
    assert methods["ndvi"].startswith("ndvi(R840,R668)")
    assert methods["ndre"].startswith("ndre(R840,R717)")
    assert methods["cirededge"].startswith("cirededge(R840,R717)")
    values = flight.set_index("trait")["value"]
    assert -1 < values["ndvi"] < 1 and values["ndvi"] > values["ndre"]  # vegetation in view


def test_dls_ratio_scales_the_panel_brf(ran, ran_with_dls):
    """With the DLS records referenced the BRF is computed from the canopy capture's DLS and
    corrected by the BRF the panel capture measures with its own DLS: the panel-referenced
    BRF times the DLS ratio ``E_dls(panel) / E_dls(canopy)`` of each band, pixel for pixel.
    On this pair (91 s apart, clear sky) that ratio is 0.985-1.166 across the bands, against
    MicaSense's panel method at 1.000 +- 0.3 % (test above): the DLS 1 is noisier than the
    light's change, which is why the importer's default keeps the panel's irradiance for
    captures of a date with a panel capture (docs/own-rig.md). The DLS records also give
    the cloudiness index and the panel BRF measured with the DLS."""
    with (ran_with_dls / "dls.csv").open() as f:
        level = {
            (r["capture_id"], r["sensor"]): float(r["dls_level_irradiance_w_m2_nm"])
            for r in csv.DictReader(f)
        }
    folder = Path("results") / "captures" / "IMG_0001"
    panel_brf = tifffile.imread(ran / folder / "brf.tif")
    dls_brf = tifffile.imread(ran_with_dls / folder / "brf.tif")
    meta = json.loads((ran_with_dls / folder / ".steps" / "brf.json").read_text())["meta"]
    assert meta["irradiance_source"] == "ils"
    bands = json.loads((ran_with_dls / folder / "frame.json").read_text())["bands"]
    factors = {}
    for i, name in enumerate(bands):
        ratio = dls_brf[i] / panel_brf[i]
        ratio = ratio[np.isfinite(ratio)]
        expected = level[("IMG_0000", name)] / level[("IMG_0001", name)]
        assert np.median(ratio) == pytest.approx(expected, rel=0.005), name
        assert np.percentile(np.abs(ratio / expected - 1.0), 95) < 0.005, name
        factors[name] = expected
    assert min(factors.values()) == pytest.approx(0.985, abs=0.002)
    assert max(factors.values()) == pytest.approx(1.166, abs=0.002)
    traits = {
        (r["capture_id"], r["trait"]): float(r["value"])
        for r in csv.DictReader((ran_with_dls / "results" / "traits.csv").open())
        if r["organ"] == "image"
    }
    assert 0.0 < traits[("IMG_0001", "cloudiness_index")] < 0.9  # clear sky, strong sun
    assert ("IMG_0000", "panel_brf_475") in traits
