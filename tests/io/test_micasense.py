"""MicaSense RedEdge reader against the upstream test values (real data, MIT licence)."""

from __future__ import annotations

import csv
import datetime as dt
import json

import numpy as np
import pytest

from phenofuse.calibrate.response import ResponseCurve, polygon_mask
from phenofuse.io.micasense import (
    camera_config,
    corrected_dn,
    panel_irradiance,
    radiance,
    read_micasense_capture,
    read_micasense_image,
    undistort,
    vignetting,
)

# The brief's bar is 0.5 %; upstream asserts 0.1 % and the reader lands within ~0.02 %
# (polygon rasterisation differs slightly from skimage.measure.grid_points_in_poly).
REL_TOL = 0.005


@pytest.fixture(scope="module")
def folder(shared_data):
    return shared_data / "micasense_rededge_2017"


@pytest.fixture(scope="module")
def expected(folder):
    rows = list(csv.DictReader((folder / "expected_values_upstream_tests.csv").open()))
    table: dict[tuple[str, str], str] = {}
    for r in rows:
        table[(r["quantity"], r["band_index"])] = r["value"]
    return table


@pytest.fixture(scope="module")
def panel_capture(folder):
    return read_micasense_capture(folder / "IMG_0000_1.tif")


def test_metadata_matches_upstream(folder, expected):
    meta = read_micasense_image(folder / "IMG_0000_1.tif").metadata
    assert meta.band_name == "Blue" and meta.band_index == 1
    assert meta.center_wavelength_nm == float(expected[("center_wavelength_nm", "1")])
    assert meta.black_level == float(expected[("black_level", "1")])
    assert meta.exposure_s == pytest.approx(float(expected[("exposure_s", "1")]))
    assert meta.gain == float(expected[("gain", "1")])
    assert (meta.width, meta.height) == (1280, 960)
    assert meta.vignetting_center_px == pytest.approx((676.703, 480.445), abs=1e-3)
    assert meta.vignetting_polynomial == pytest.approx(
        json.loads(expected[("vignette_polynomial", "1")]), rel=1e-3
    )
    assert meta.distortion == pytest.approx(
        json.loads(expected[("distortion_k1_k2_k3_p1_p2", "1")]), rel=1e-3
    )
    assert meta.principal_point_px == pytest.approx((627.6, 479.9), abs=0.1)
    assert meta.focal_length_px == pytest.approx(1449.4, abs=0.1)
    assert meta.dls_irradiance_w_m2_nm == pytest.approx(1.0848, abs=1e-4)
    assert meta.dls_yaw_pitch_roll_rad == pytest.approx(
        (-3.070222992336269, -0.18812839845718335, -0.013387829297356699)
    )
    assert meta.utc_time == dt.datetime(2017, 10, 19, 20, 40, 39, 200174, tzinfo=dt.UTC)
    assert (meta.latitude_deg, meta.longitude_deg, meta.altitude_m) == pytest.approx(
        (36.576096, -119.4352689, 101.861)
    )


def test_capture_reads_five_bands_in_order(panel_capture):
    assert [im.metadata.band_name for im in panel_capture] == [
        "Blue",
        "Green",
        "Red",
        "NIR",
        "Red edge",
    ]
    assert len({im.metadata.capture_id for im in panel_capture}) == 1
    for im in panel_capture:
        assert im.raw.dtype == np.uint16 and im.raw.shape == (960, 1280)


@pytest.mark.parametrize("band", [1, 2, 3, 4, 5])
def test_panel_raw_radiance_irradiance_within_half_percent(panel_capture, expected, band):
    """Raw mean DN, radiance and π L / ρ inside the upstream panel polygons (undistorted
    images, as upstream's Panel class does)."""
    im = panel_capture[band - 1]
    poly = np.array(json.loads(expected[("panel_corners_xy", str(band))]), dtype=float)
    mask = polygon_mask(im.raw.shape, poly)
    raw_mean = undistort(im.raw, im.metadata)[mask].mean()
    rad_mean = float(undistort(radiance(im.raw, im.metadata), im.metadata)[mask].mean())
    rho = float(expected[("panel_reflectance_used", str(band))])
    key = str(band)
    assert raw_mean == pytest.approx(float(expected[("panel_raw_mean_DN", key)]), rel=REL_TOL)
    assert rad_mean == pytest.approx(
        float(expected[("panel_radiance_mean_W_m2_sr_nm", key)]), rel=REL_TOL
    )
    assert panel_irradiance(rad_mean, rho) == pytest.approx(
        float(expected[("panel_irradiance_pi_L_over_rho_W_m2_nm", key)]), rel=REL_TOL
    )


def test_blue_panel_statistics(panel_capture, expected):
    """Pixel count and spread of the Blue panel region (upstream test_panel.py)."""
    im = panel_capture[0]
    poly = np.array(json.loads(expected[("panel_corners_xy", "1")]), dtype=float)
    mask = polygon_mask(im.raw.shape, poly)
    assert mask.sum() == pytest.approx(26005, rel=0.02)
    raw = undistort(im.raw, im.metadata)[mask]
    assert raw.std() == pytest.approx(738.0, rel=0.05)
    rad = undistort(radiance(im.raw, im.metadata), im.metadata)[mask]
    assert rad.std() == pytest.approx(0.0033872969661854742, rel=0.02)


def test_vignetting_is_one_at_centre(panel_capture):
    meta = panel_capture[0].metadata
    v = vignetting(meta)
    cx, cy = meta.vignetting_center_px
    assert v[round(cy), round(cx)] == pytest.approx(1.0, abs=1e-3)
    assert v[0, 0] > 1.2  # corners are darkened by the lens, so V brightens them


def test_phenofuse_brf_equals_micasense_reflectance(panel_capture, expected):
    """The camera_config / corrected_dn route through the phenofuse BRF formula reproduces
    MicaSense's reflectance π L / E, here the panel's own 0.67 with E from the panel."""
    im = panel_capture[0]
    meta = im.metadata
    cam = camera_config(meta)
    curve = ResponseCurve.from_config(cam.response_model, cam.response_coefficients)
    poly = np.array(json.loads(expected[("panel_corners_xy", "1")]), dtype=float)
    mask = polygon_mask(im.raw.shape, poly)
    e_spectral = float(expected[("panel_irradiance_pi_L_over_rho_W_m2_nm", "1")])
    e_band = e_spectral * cam.bandwidth_nm  # W m-2 over the 20-nm band
    dn = undistort(corrected_dn(im.raw, meta), meta)
    brf = np.pi * curve.hlens(dn[mask], dtype=np.float64) / (e_band * meta.exposure_s)
    assert brf.mean() == pytest.approx(0.67, rel=REL_TOL)


def test_not_a_micasense_file(tmp_path):
    import tifffile

    from phenofuse.io.micasense import MicaSenseError

    path = tmp_path / "IMG_0000_1.tif"
    tifffile.imwrite(path, np.zeros((4, 4), np.uint16))
    with pytest.raises(MicaSenseError, match="XMP"):
        read_micasense_image(path)


def test_flight_capture_gain_and_exposure(folder):
    """IMG_0001 (flight, 91 s later): Red and Red edge at ISO 200 (gain 2), per SOURCE.md."""
    images = read_micasense_capture(folder / "IMG_0001")
    meta = {im.metadata.band_name: im.metadata for im in images}
    assert meta["Red"].gain == 2.0 and meta["Red edge"].gain == 2.0 and meta["NIR"].gain == 1.0
    assert meta["Blue"].exposure_s == pytest.approx(0.001395)
    assert meta["Green"].dls_irradiance_w_m2_nm == pytest.approx(0.7664444, rel=1e-6)
    t0 = read_micasense_image(folder / "IMG_0000_1.tif").metadata.utc_time
    assert (meta["Blue"].utc_time - t0).total_seconds() == pytest.approx(91, abs=1)
    # Doubling the gain halves the radiance of the same DN.
    raw = images[2].raw
    one = radiance(raw, meta["Red"].__class__(**{**meta["Red"].__dict__, "iso": 100.0}))
    np.testing.assert_allclose(radiance(raw, meta["Red"]), one / 2, rtol=1e-6)
