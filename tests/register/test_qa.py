"""QA helpers, fusion and the strategy rules."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.calibrate.ddtm import geometric_ddtm
from phenofuse.params.registration import StrategyConfig
from phenofuse.register import RegistrationParams, Transform, canopy_distance, register_slave
from phenofuse.register.bspline import jacobian_determinant
from phenofuse.register.fusion import largest_rectangle, local_mean
from phenofuse.register.qa import (
    Tolerance,
    checkerboard,
    control_point_error_mm,
    ddtm_family,
    depth_range,
    deviation_tolerance,
    expected_parallax_mm,
    field_plausibility,
    homography_plausibility,
    overlay,
    plant_mask_error,
    scene_depth_range,
)

PQ = RegistrationParams().plausibility
pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def test_homography_plausibility_rules():
    H0 = np.array([[1.0, 0, 10], [0, 1.0, -5], [0, 0, 1]])
    tol = Tolerance(mm=20.0, mm_per_slave_px=2.0, mm_per_master_px=2.0)  # 10 px
    v = homography_plausibility(H0 @ np.diag([1.0, 1.0, 1.0]), H0, (640, 512), PQ, tol)
    assert v.ok and v.metrics["deviation_px"] == pytest.approx(0.0, abs=1e-9)
    shifted = H0.copy()
    shifted[0, 2] += 11  # 11 px = 22 mm > 20 mm
    v = homography_plausibility(shifted, H0, (640, 512), PQ, tol)
    assert not v.ok and v.reason.startswith("deviation from DDTM 22.0 mm (11.0 px)")
    shifted[0, 2] -= 2  # 9 px = 18 mm
    assert homography_plausibility(shifted, H0, (640, 512), PQ, tol).ok
    # only the part of the slave the DDTM puts inside the master frame is judged: a 2 %
    # zoom about the master centre moves the far slave corners more than the inside ones
    zoom = np.array([[1.02, 0, -6.4], [0, 1.02, -5.12], [0, 0, 1]]) @ H0
    wide = homography_plausibility(zoom, H0, (1280, 1024), PQ, tol)
    inner = homography_plausibility(zoom, H0, (1280, 1024), PQ, tol, master_shape=(512, 640))
    assert inner.metrics["deviation_px"] < 0.5 * wide.metrics["deviation_px"]
    flipped = np.diag([-1.0, 1.0, 1.0]) @ H0
    assert not homography_plausibility(flipped, H0, (640, 512), PQ, tol).ok
    folded = np.array([[1.0, 0, 0], [0, 1.0, 0], [0.004, 0, 1]])  # horizon inside the frame
    assert not homography_plausibility(folded, np.eye(3), (640, 512), PQ, tol).ok
    assert not homography_plausibility(np.full((3, 3), np.nan), H0, (640, 512), PQ, tol).ok


def test_a_deviation_no_plane_in_range_explains_is_rejected():
    """Depth moves a slave only along its baseline: a shift of parallax size across it is an
    error, though the parallax rule alone (size only) lets it pass."""
    from phenofuse.geometry import rig_cameras
    from phenofuse.simulate.rig import thesis_rig

    cams = rig_cameras(thesis_rig(0.5))
    slave, master = cams["ms900"], cams["ms800"]  # 35 mm beside the master, along x
    d, near_far = 1.45, scene_depth_range(1.45, PQ, (1.0, 1.6))
    assert near_far == (1.0, 1.6)
    family = ddtm_family(lambda z: geometric_ddtm(slave, master, z), near_far)
    tol = deviation_tolerance(slave, master, d, PQ, near_far)
    H_d = geometric_ddtm(slave, master, d)
    wh = (slave.width, slave.height)
    # a plane at the near end of the range: within the parallax tolerance and on the family
    v = homography_plausibility(geometric_ddtm(slave, master, 1.05), H_d, wh, PQ, tol, None, family)
    assert v.ok and v.metrics["off_plane_mm"] < 1.0, v
    # a shift across the baseline (along y) of 90 % of the parallax tolerance
    px = 0.9 * tol.mm / tol.mm_per_slave_px
    across = np.array([[1.0, 0, 0], [0, 1.0, px], [0, 0, 1]]) @ H_d
    size_only = homography_plausibility(across, H_d, wh, PQ, tol)
    assert size_only.ok  # the parallax rule alone accepts it ...
    v = homography_plausibility(across, H_d, wh, PQ, tol, None, family)
    assert not v.ok and v.reason.startswith("no plane in the depth range explains it"), v
    assert v.metrics["off_plane_mm"] > PQ.max_off_plane_mm


def test_tolerance_is_physical_and_scale_free():
    from phenofuse.geometry import rig_cameras
    from phenofuse.simulate.rig import thesis_rig

    full, quarter = rig_cameras(thesis_rig()), rig_cameras(thesis_rig(0.25))
    rng = (1.30, 1.60)
    # ms900 is 35 mm beside the master: b d (1/z_near - 1/z_far) = 0.035 x 1.45 x 0.1442 m
    par = expected_parallax_mm(full["ms900"], full["ms800"], 1.45, rng)
    assert par == pytest.approx(35.0 * 1.45 * (1 / 1.30 - 1 / 1.60), rel=1e-3)
    # the DDTM plane always counts as one end of the range
    assert expected_parallax_mm(full["ms900"], full["ms800"], 1.7, rng) == pytest.approx(
        35.0 * 1.7 * (1 / 1.30 - 1 / 1.70), rel=1e-3
    )
    t1 = deviation_tolerance(full["ms900"], full["ms800"], 1.45, PQ, rng)
    t4 = deviation_tolerance(quarter["ms900"], quarter["ms800"], 1.45, PQ, rng)
    assert t1.mm == pytest.approx(PQ.max_deviation_mm + PQ.parallax_factor * par)
    assert t4.mm == pytest.approx(t1.mm)  # same millimetres at any resolution ...
    assert t1.slave_px == pytest.approx(4 * t4.slave_px, rel=1e-3)  # ... 4x the pixels
    # without depth: distance -+ assumed_depth_range_m
    t0 = deviation_tolerance(full["ms900"], full["ms800"], 1.45, PQ)
    r = PQ.assumed_depth_range_m
    assert t0.parallax_mm == pytest.approx(35.0 * 1.45 * (1 / (1.45 - r) - 1 / (1.45 + r)))


def test_jacobian_detects_folds():
    y, x = np.mgrid[0:64, 0:64].astype(np.float32)
    smooth = 2.0 * np.sin(x / 10.0)
    assert jacobian_determinant(smooth, np.zeros_like(smooth)).min() > 0.5
    fold = -1.5 * x  # p -> p - 1.5 x: orientation reversed
    jac = jacobian_determinant(fold, np.zeros_like(fold))
    assert jac.max() < 0
    m = {"min_jacobian": float(jac.min()), "max_jacobian": 1.0, "max_displacement_px": 3.0}
    tol = Tolerance(mm=20.0, mm_per_slave_px=2.0, mm_per_master_px=2.0)
    assert not field_plausibility(m, PQ, tol).ok
    m["min_jacobian"] = 0.8
    assert field_plausibility(m, PQ, tol).ok
    m.update(p95_displacement_px=10.5, max_displacement_px=12.0)  # p95 21 mm > 20 mm
    v = field_plausibility(m, PQ, tol)
    assert not v.ok and v.reason.startswith("local displacement p95 21.0 mm"), v.reason
    m.update(p95_displacement_px=5.0, max_displacement_px=31.0)  # 62 mm > 3 x 20 mm
    v = field_plausibility(m, PQ, tol)
    assert not v.ok and v.reason.startswith("local displacement max 62.0 mm"), v.reason


def test_plant_mask_error_and_control_points():
    master = np.zeros((10, 10), bool)
    master[2:8, 2:8] = True
    slave = np.roll(master, 1, axis=1)
    # 6 of the 36 slave plant pixels fall outside the master mask
    assert plant_mask_error(master, slave) == pytest.approx(100 * 6 / 36)
    assert np.isnan(plant_mask_error(master, np.zeros_like(master)))
    T = Transform.homography(np.array([[1.0, 0, 2.0], [0, 1, 0], [0, 0, 1]]), (10, 10))
    # master px (5, 5) reads slave (3, 5); the truth is (4, 5): 1 px at 1.6 m, f = 1600 px
    e = control_point_error_mm(
        T, np.array([[5.0, 5.0]]), np.array([[4.0, 5.0]]), np.array([1.6]), 1600.0
    )
    assert e[0] == pytest.approx(1.0)


def test_largest_rectangle_and_local_mean():
    m = np.zeros((100, 120), bool)
    m[10:90, 20:110] = True
    m[50:60, 20:30] = False
    x0, y0, x1, y1 = largest_rectangle(m, cell_px=2)
    assert m[y0:y1, x0:x1].all()
    assert (x1 - x0) * (y1 - y0) >= 80 * 80
    img = np.arange(25, dtype=np.float32).reshape(5, 5)
    w = np.ones((5, 5), bool)
    w[0, 0] = False
    out = local_mean(img, w, 3)
    assert out[2, 2] == pytest.approx(img[1:4, 1:4].mean())
    assert out[0, 1] == pytest.approx(np.mean([1, 2, 5, 6, 7]))


def test_visuals_shapes():
    a = np.random.default_rng(0).random((64, 96)).astype(np.float32)
    cb = checkerboard(a, 1 - a, tile_px=16)
    assert cb.shape == (64, 96) and cb.dtype == np.uint8
    assert cb[0, 0] != cb[0, 16] or cb[1, 1] != cb[1, 17]
    ov = overlay(a, a)
    assert ov.shape == (64, 96, 3) and np.array_equal(ov[..., 0], ov[..., 1])


def test_thermal_never_gets_a_bspline():
    with pytest.raises(ValueError, match="never get a B-spline"):
        StrategyConfig(methods=["ddtm"], thermal_methods=["bspline"], erosion_px=1, window_px=1)
    p = RegistrationParams(strategy="accurate")
    assert "bspline" not in p.chain(thermal=True)
    with pytest.raises(ValueError, match="strategy"):
        RegistrationParams(strategy="fast", strategies={})


@pytest.mark.slow
def test_accurate_bspline_on_synthetic(capture):
    """DDTM + B-spline (coarse) on 900 nm beats DDTM; thermal is forced to a global method."""
    d = canopy_distance(capture.depth)
    m = capture.cameras["ms800"]
    p = RegistrationParams(strategy="accurate")
    r = register_slave(
        capture.images["ms800"],
        capture.images["ms900"],
        m,
        capture.cameras["ms900"],
        p.chain(False),
        p,
        d,
        name="ms900",
        # the scene's depth range (boxes 0.3-0.8 m above the soil) sets the parallax the
        # B-spline may follow; without it the tolerance assumes d +- 0.3 m
        depth_range_m=depth_range(capture.depth, p.plausibility),
    )
    assert r.method == "bspline"
    P, Q, Z = capture.control_points("ms900", n=200, seed=3)
    f = capture.cameras["ms900"].K[0, 0]
    e_bs = np.nanmean(control_point_error_mm(r.transform, P, Q, Z, f))
    H = geometric_ddtm(capture.cameras["ms900"], m, d)
    e_dd = np.nanmean(control_point_error_mm(Transform.homography(H, (512, 640)), P, Q, Z, f))
    # measured: 0.6 mm vs 5.3 mm (thesis 900 nm: B-spline 1.9 mm, DDTM 5.2 mm)
    assert e_bs < 0.5 * e_dd, (e_bs, e_dd)
    rt = register_slave(
        capture.images["ms800"],
        capture.images["thermal"],
        m,
        capture.cameras["thermal"],
        ["bspline", "ecc", "ddtm"],
        p,
        d,
        name="thermal",
        kind="thermal",
    )
    assert rt.attempts[0].reason.startswith("skipped: thermal")
    assert rt.method in ("ecc", "ddtm")
    fine = register_slave(
        capture.images["ms800"],
        capture.images["ms490"],
        m,
        capture.cameras["ms490"],
        ["bspline_fine", "ddtm"],
        p,
        d,
        name="ms490",
    )
    assert fine.attempts[0].reason.startswith("skipped: fine B-spline is mono-modal")


@pytest.mark.slow
def test_bspline_working_resolution(capture):
    """Elastix at half size (upsampled field) keeps most of the full-size B-spline's gain."""
    from phenofuse.register.bspline import working_factor

    assert working_factor((1024, 1280), 640) == 2
    assert working_factor((512, 640), 640) == 1
    assert working_factor((1024, 1280), 0) == 1
    d = canopy_distance(capture.depth)
    m = capture.cameras["ms800"]
    p = RegistrationParams(strategy="accurate")
    p.bspline.working_max_side_px = 320  # 640 x 512 master -> elastix at 320 x 256
    r = register_slave(
        capture.images["ms800"],
        capture.images["ms900"],
        m,
        capture.cameras["ms900"],
        ["bspline"],
        p,
        d,
        name="ms900",
        depth_range_m=depth_range(capture.depth, p.plausibility),
    )
    assert r.method == "bspline"
    assert r.attempts[-1].metrics["working_factor"] == 2.0
    P, Q, Z = capture.control_points("ms900", n=200, seed=3)
    f = capture.cameras["ms900"].K[0, 0]
    e_bs = np.nanmean(control_point_error_mm(r.transform, P, Q, Z, f))
    H = geometric_ddtm(capture.cameras["ms900"], m, d)
    e_dd = np.nanmean(control_point_error_mm(Transform.homography(H, (512, 640)), P, Q, Z, f))
    # measured 0.80 mm at half size vs 15.8 mm for the DDTM on these points (full size
    # ~0.6 mm); a wrong x2 scaling or a half-pixel shift of the upsampled field adds >= 1 px
    # (1-2 mm at this scale), which 1.5 mm is meant to catch
    assert e_bs < 1.5, (e_bs, e_dd)
    assert e_bs < 0.2 * e_dd, (e_bs, e_dd)


def test_implausible_offset_of_a_slave_without_pose_names_the_pose_command():
    """A rig built by hand gives its slaves no pose: the DDTM then expects no parallax, a
    correct SIFT refinement of the ~11 px parallax is rejected, and the reason says why and
    what to run. The same images with the slave's true pose pass without the hint."""
    import cv2

    from phenofuse.geometry import PinholeCamera, rig_cameras
    from phenofuse.register.qa import missing_pose_hint
    from phenofuse.simulate.rig import thesis_rig

    cams = rig_cameras(thesis_rig(0.25))
    master, slave = cams["ms800"], cams["ms550"]  # ms550: 35 mm beside the master
    assert missing_pose_hint("ms550", slave, master) == ""
    assert missing_pose_hint("ms800", master, master) == ""
    unknown = PinholeCamera(
        "ms550", slave.width, slave.height, slave.K, slave.dist, np.eye(3), np.zeros(3)
    )
    # a textured plane 1.45 m away, seen by the slave through its true pose
    rng = np.random.default_rng(0)
    tex = cv2.GaussianBlur(
        rng.random((master.height, master.width)).astype(np.float32), (0, 0), 1.5
    )
    d = 1.45
    H = geometric_ddtm(slave, master, d)
    img = cv2.warpPerspective(tex, H, (slave.width, slave.height), flags=cv2.WARP_INVERSE_MAP)
    p = RegistrationParams()
    ok = register_slave(tex, img, master, slave, ["sift", "ddtm"], p, d, name="ms550")
    assert ok.method == "sift" and ok.qc == ""
    r = register_slave(tex, img, master, unknown, ["sift", "ddtm"], p, d, name="ms550")
    assert r.method == "ddtm"
    reason = r.attempts[0].reason
    assert reason.startswith("implausible: deviation from DDTM"), reason
    assert "rig.toml gives ms550 no pose (position_mm = [0, 0, 0])" in reason
    assert "phenofuse calibrate poses" in reason and "[registration.plausibility]" in reason
    # in the QC record the hint comes once, after the rejected methods
    assert r.qc.startswith("fallback: sift: implausible:") and r.qc.count("no pose") == 1
