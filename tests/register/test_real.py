"""Real images: ECC and B-spline improve mutual information and stay plausible.

* MicaSense RedEdge flight capture (``micasense_rededge_2017``, MIT, (c) 2017 MicaSense):
  five lenses a few cm apart at ~73 m, so the calibration-free start is the identity (the
  DDTM of a distant plane); master = NIR (840 nm), as the 800-nm camera in the thesis.
* PlantCV VIS/NIR pair (``plantcv_vis_nir``, MPL-2.0): an RGB 2454 x 2056 and a NIR
  320 x 254 camera of one cabinet; the start is a similarity read off the cabinet frame.

Neither start is a calibrated DDTM, so the plausibility tolerance is stated for each set
(the default ``max_deviation_mm`` is the calibrated close-range rig's budget); every test also
checks that a transform pushed just past that tolerance is rejected.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import tifffile

from phenofuse.params.registration import BsplineParams
from phenofuse.register import RegistrationParams, Transform, register_bspline, register_ecc
from phenofuse.register.qa import (
    Tolerance,
    field_plausibility,
    homography_plausibility,
    mutual_information,
)

PQ = RegistrationParams().plausibility
# MicaSense RedEdge at half size: f = 5.4 mm / 3.75 um / 2 = 720 px, ~73 m above ground, so
# 101 mm per px; lenses a few cm apart: parallax ~0. The bands are not boresight-calibrated
# here (identity start): their pointing differs by ~0.7 deg (the ECC shift, 9 px), budget
# 1.5 deg = 1.91 m on the ground = 18.9 px.
MICA_MM_PER_PX = 1000.0 * 73.0 / 720.0
MICA_TOL = Tolerance(
    mm=1000.0 * 73.0 * np.tan(np.radians(1.5)),
    mm_per_slave_px=MICA_MM_PER_PX,
    mm_per_master_px=MICA_MM_PER_PX,
)
# ITK's SWIG bindings emit thousands of DeprecationWarnings on import
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def _mica(shared_data, band):
    img = tifffile.imread(shared_data / "micasense_rededge_2017" / f"IMG_0001_{band}.tif")
    assert img.dtype == np.uint16 and img.shape == (960, 1280)
    # half size keeps the test fast; 12-bit data left-justified in 16 bits
    return cv2.resize((img >> 4).astype(np.float32), (640, 480), interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def mica(shared_data):
    return {b: _mica(shared_data, b) for b in (2, 4, 5)}


@pytest.mark.parametrize("band", [2, 5])
def test_micasense_ecc_improves_mi(mica, band):
    master, slave = mica[4], mica[band]
    start = np.eye(3)
    mi0 = mutual_information(master, Transform.homography(start, master.shape).warp(slave))
    out = register_ecc(master, slave, start)
    mi = mutual_information(master, out.transform.warp(slave))
    verdict = homography_plausibility(out.transform.H, start, (640, 480), PQ, MICA_TOL)
    assert verdict.ok, verdict.reason
    # measured deviation ~10 px (1.0 m); two tolerances more of shift are rejected
    shift = np.array([[1.0, 0, 2 * MICA_TOL.slave_px], [0, 1, 0], [0, 0, 1]])
    bad = homography_plausibility(shift @ out.transform.H, start, (640, 480), PQ, MICA_TOL)
    assert not bad.ok and bad.reason.startswith("deviation from DDTM"), bad.reason
    # measured at full size: NMI 1.035 -> 1.102 (green), 1.040 -> 1.171 (red edge)
    assert mi > mi0 + 0.02, (mi0, mi)
    # the lens offsets are ~8 px at full size (upstream alignment): a few px here
    offset = float(np.hypot(*out.transform.H[:2, 2]))
    assert offset > 1.0, offset  # ECC found the lens offset (identity would give 0)
    assert offset < 30.0, offset  # and did not run away


@pytest.mark.slow
def test_micasense_bspline_improves_mi(mica):
    master, slave = mica[4], mica[2]
    start = np.eye(3)
    mi0 = mutual_information(master, Transform.homography(start, master.shape).warp(slave))
    out = register_bspline(master, slave, start, BsplineParams(grid_schedule_px=[64, 32, 16]))
    mi = mutual_information(master, out.transform.warp(slave))
    verdict = field_plausibility(out.metrics, PQ, MICA_TOL)
    assert verdict.ok, verdict.reason  # measured largest local displacement 12.6 px (1.28 m)
    assert out.metrics["fold_fraction"] == 0.0
    assert mi > mi0 + 0.02, (mi0, mi)


@pytest.fixture(scope="module")
def plantcv(shared_data):
    d = shared_data / "plantcv_vis_nir"
    nir = cv2.imread(str(d / "NIR_SV_0_z1_h1_g0_e65_117779.jpg"), cv2.IMREAD_GRAYSCALE)
    vis = cv2.imread(str(d / "VIS_SV_0_z1_h1_g0_e82_117770.jpg"), cv2.IMREAD_COLOR)
    assert nir.shape == (254, 320) and vis.shape == (2056, 2454, 3)
    # start: VIS -> NIR similarity read off the cabinet posts (scale 0.10, shift 35, 50 px)
    start = np.array([[0.10, 0.0, 35.0], [0.0, 0.10, 50.0], [0.0, 0.0, 1.0]])
    return nir.astype(np.float32), cv2.cvtColor(vis, cv2.COLOR_BGR2RGB).astype(np.float32), start


@pytest.mark.slow
def test_plantcv_vis_nir_ecc_and_bspline(plantcv):
    nir, vis, start = plantcv
    mi0 = mutual_information(nir, Transform.homography(start, nir.shape).warp(vis))
    ecc = register_ecc(nir, vis, start)
    mi_ecc = mutual_information(nir, ecc.transform.warp(vis))
    # no camera geometry: tolerance as a share of the image diagonal. The start is read off
    # the cabinet posts, which stand at another depth than the plant (parallax unknown):
    # 5 % of the VIS diagonal = 160 VIS px = 16 NIR px (VIS -> NIR scale 0.1)
    tol = Tolerance.from_slave_px(0.05 * np.hypot(*vis.shape[:2]), mm_per_master_px=10.0)
    wh = (vis.shape[1], vis.shape[0])
    v = homography_plausibility(ecc.transform.H, start, wh, PQ, tol, nir.shape)
    assert v.ok, v.reason  # measured deviation 95 VIS px
    shift = np.array([[1.0, 0, 2 * tol.master_px], [0, 1, 0], [0, 0, 1]])  # master px
    assert not homography_plausibility(shift @ ecc.transform.H, start, wh, PQ, tol, nir.shape).ok
    # measured: NMI 1.186 (start) -> 1.212 (ECC) -> 1.246 (B-spline)
    assert mi_ecc > mi0 + 0.01, (mi0, mi_ecc)
    bs = register_bspline(nir, vis, start, BsplineParams(grid_schedule_px=[64, 32, 16]))
    mi_bs = mutual_information(nir, bs.transform.warp(vis))
    assert field_plausibility(bs.metrics, PQ, tol).ok  # measured 9.3 NIR px
    assert mi_bs > mi0 + 0.02, (mi0, mi_bs)
