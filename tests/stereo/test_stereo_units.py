"""Unit checks of the stereo stage: input errors, 8-bit mapping, filling, geometry, traits."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from phenofuse.geometry import PinholeCamera, rotation_matrix
from phenofuse.params.stereo import StereoParams
from phenofuse.stereo.depth import depth_from_disparity, estimate_ground_distance, left_points
from phenofuse.stereo.descriptors import (
    ear_top_height,
    height_descriptors,
    height_traits,
    leaf_angles,
    plausible_height_pct,
)
from phenofuse.stereo.disparity import (
    bad_pixel_rate,
    compute_disparity,
    piles_up_at_limit,
    to_8bit_pair,
    yun_fill,
)
from phenofuse.stereo.errors import StereoInputError
from phenofuse.stereo.measure import stereo_capture
from phenofuse.stereo.rectify import rectify_pair


def _pair(width=320, height=256, dist=(0.0,) * 5, rot=(0.0, 0.0, 0.0)):
    f = width / 2 / np.tan(np.radians(44.3 / 2))
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1.0]])
    d = np.asarray(dist, float)
    left = PinholeCamera("l", width, height, K, d, np.eye(3), np.array([-0.025, 0, 0]))
    right = PinholeCamera("r", width, height, K, d, rotation_matrix(rot), np.array([0.025, 0, 0]))
    return left, right


# --- bad input -> typed errors ------------------------------------------------------------
def test_bad_inputs_raise_stereo_input_error():
    left_cam, right_cam = _pair()
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (256, 320, 3), dtype=np.uint8)
    cases = [
        (None, img, "missing_image"),
        (img, img[:200], "size_mismatch"),
        (np.zeros_like(img), np.zeros_like(img), "blank_image"),
        (img[:, :300], img[:, :300], "camera_mismatch"),
    ]
    for left, right, reason in cases:
        with pytest.raises(StereoInputError) as exc:
            stereo_capture(left, right, left_cam, right_cam)
        assert exc.value.reason == reason
    with pytest.raises(StereoInputError) as exc:
        rectify_pair(right_cam, left_cam)
    assert exc.value.reason == "swapped_pair"


def test_compute_disparity_rejects_bad_arrays():
    a = np.full((64, 96), 7, np.uint8)
    b = np.random.default_rng(0).integers(0, 255, (64, 96), dtype=np.uint8)
    for left, right, reason in [
        (a, b, "blank_image"),
        (b, b[:, :80], "size_mismatch"),
        (b.astype(np.uint16), b, "bad_shape"),
    ]:
        with pytest.raises(StereoInputError) as exc:
            compute_disparity(left, right, StereoParams())
        assert exc.value.reason == reason


# --- > 8-bit conversion -------------------------------------------------------------------
def test_12bit_mapping_preserves_contrast_and_is_shared():
    rng = np.random.default_rng(1)
    # an under-exposed 12-bit pair using only DN 100-500 of 0-4095
    left = rng.integers(100, 500, (200, 300), dtype=np.uint16)
    right = (left * 0.9).astype(np.uint16)
    l8, r8 = to_8bit_pair(left, right, 12)
    assert l8.dtype == np.uint8
    # a plain 4-bit shift would leave 25 grey levels; the stretch uses nearly all 256
    assert len(np.unique(l8)) > 200 and len(np.unique(left >> 4)) <= 26
    # one mapping for both views: equal DN give equal grey levels in both outputs
    row = np.full((1, 300), 300, np.uint16)
    a, b = to_8bit_pair(np.concatenate([left, row]), np.concatenate([right, row]), 12)
    assert a[-1, 0] == b[-1, 0]
    assert a[:-1].mean() > b[:-1].mean()  # the darker right view stays darker


# --- filling and widening -----------------------------------------------------------------
def test_yun_fill_only_where_enough_neighbours():
    d = np.full((40, 40), 10.0, np.float32)
    d[5, 5] = np.nan  # isolated hole: filled
    d[20:36, 20:36] = np.nan  # large gap: only its rim can be reached
    out = yun_fill(d, window=5, min_valid=0.5, iterations=1)
    assert out[5, 5] == pytest.approx(10.0)
    assert np.isnan(out[28, 28])
    assert np.isfinite(out[20, 20])  # corner pixel of the gap: 16 of 25 neighbours valid
    # no valid neighbour anywhere -> nothing invented
    assert np.isnan(yun_fill(np.full((9, 9), np.nan, np.float32))).all()


def test_widening_detects_pile_up():
    d = np.r_[np.full(900, 20.0), np.full(100, 63.0)].astype(np.float32)
    assert piles_up_at_limit(d, 63, 0.05)
    assert not piles_up_at_limit(d[:900], 63, 0.05)


def test_disparity_range_widened_on_shifted_pair():
    rng = np.random.default_rng(3)
    base = cv2.GaussianBlur(rng.random((200, 420)).astype(np.float32), (0, 0), 1.0)
    base = np.clip((base - base.min()) / np.ptp(base) * 255, 0, 255).astype(np.uint8)
    shift = 80  # true disparity beyond the 64-px initial range
    left, right = base[:, :-shift], base[:, shift:]  # left x matches right x - shift
    params = StereoParams(block_size=7, num_disparities=64, fill="none", subpixel_refine=True)
    res = compute_disparity(left, right, params)
    assert res.widened >= 1 and res.num_disparities >= 96
    d = res.raw[:, res.num_disparities :]
    assert np.nanmedian(d) == pytest.approx(shift, abs=0.25)
    assert (
        bad_pixel_rate(res.raw, np.full(res.raw.shape, float(shift)), 1.0, np.isfinite(res.raw)) < 5
    )
    fixed = compute_disparity(left, right, params.model_copy(update={"auto_widen": False}))
    assert fixed.num_disparities == 64
    assert np.nanmedian(fixed.raw) < shift - 5 or np.isnan(fixed.raw).mean() > 0.5


# --- geometry -----------------------------------------------------------------------------
def test_depth_from_disparity():
    z = depth_from_disparity(np.array([[10.0, 0.0, np.nan]]), 1000.0, 0.05, scale=2.0)
    assert z[0, 0] == pytest.approx(2.5)  # 0.05 * 1000 / 20
    assert np.isnan(z[0, 1]) and np.isnan(z[0, 2])


def test_left_points_exact_with_distortion_and_rotation():
    """Back-mapping from the rectified binned grid to the left original grid is exact."""
    left, right = _pair(640, 512, (-0.05, 0.01, 0, 0, 0), (0.3, -0.4, 0.2))
    rect = rectify_pair(left, right)
    b, D = 2, 1.6
    h, w = left.height // b, left.width // b
    ys, xs = np.mgrid[0:h, 0:w].astype(float)
    xr, yr = xs * b + (b - 1) / 2, ys * b + (b - 1) / 2
    f, (cx, cy) = rect.focal_px, rect.principal_point
    ray = np.stack([(xr - cx) / f, (yr - cy) / f, np.ones_like(xr)], -1) @ rect.R1
    X = ray * (D / ray[..., 2])[..., None] + left.C  # ground plane z = D, rig frame
    q = right.project(X.reshape(-1, 3)).reshape(-1, 1, 2)
    q = cv2.undistortPoints(q, right.K, right.dist, R=rect.R2, P=rect.P2).reshape(h, w, 2)
    disp = ((xr - q[..., 0]) / b).astype(np.float32)
    pts = left_points(disp, rect, b)
    z = pts[..., 2]
    inner = z[20:-20, 20:-20]
    assert np.nanmax(np.abs(inner - D)) < 1e-4
    # x, y follow the left camera's own rays
    pix = np.array([[320.0, 256.0], [100.0, 80.0]])
    for u, v in pix:
        p = pts[int(v), int(u)]
        proj = left.project((p + left.C)[None])[0]
        assert np.allclose(proj, [u, v], atol=0.05)


def test_ground_estimate_from_soil_and_fallback():
    depth = np.full((100, 100), 1.6, np.float32)
    depth[:40] = 1.2  # plants
    soil = np.ones_like(depth, bool)
    soil[:40] = False
    assert estimate_ground_distance(depth, soil) == (pytest.approx(1.6), "soil_mode")
    g, method = estimate_ground_distance(depth, np.zeros_like(soil))
    assert method == "depth_p99" and g == pytest.approx(1.6)
    assert estimate_ground_distance(np.full((4, 4), np.nan, np.float32), None)[1] == "unavailable"


# --- descriptors --------------------------------------------------------------------------
def test_height_descriptors_and_plausible_share():
    h = np.linspace(0.0, 1.0, 101, dtype=np.float32).reshape(1, -1)
    plant = np.ones_like(h, bool)
    d = height_descriptors(h, plant)
    assert d["height_median"] == (pytest.approx(0.5), "m")
    assert d["height_p95"][0] == pytest.approx(0.95)
    h2 = h.copy()
    h2[0, :10] = np.nan
    # plausible top 1.6 - 0.6 = 1.0 m: the 10 NaN pixels are implausible
    assert plausible_height_pct(h2, plant, 1.6, 0.6) == pytest.approx(100 * 91 / 101)
    assert plausible_height_pct(h, plant, 1.3, 0.6) == pytest.approx(100 * 71 / 101)
    assert height_descriptors(h, np.zeros_like(plant)) == {}


def test_ear_top_height_mean_of_object_p95():
    h = np.zeros((50, 50), np.float32)
    ears = np.zeros_like(h, bool)
    h[5:15, 5:15] = np.linspace(0.6, 0.8, 100).reshape(10, 10)
    ears[5:15, 5:15] = True
    h[30:40, 30:40] = 0.5
    ears[30:40, 30:40] = True
    ears[45, 45] = True  # a 1-px speck is ignored
    top = ear_top_height(h, ears, min_pixels=20)
    p95 = np.percentile(np.linspace(0.6, 0.8, 100), 95)
    assert top == pytest.approx((p95 + 0.5) / 2)
    traits = height_traits(h, ears, ear_mask=ears, depth=1.6 - h, ground_distance_m=1.6)
    assert traits["ear_top_height"][0] == pytest.approx(top)
    assert traits["canopy_distance"][1] == "m"


def test_leaf_angles_of_analytic_planes():
    H, W = 120, 160
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    mask = np.ones((H, W), bool)
    for slope in (0.0, 20.0, 60.0):
        x, y = xs * 1e-3, ys * 1e-3
        z = 1.5 + np.tan(np.radians(slope)) * y
        pts = np.stack([x, y, z], -1).astype(np.float32)
        a = leaf_angles(pts, mask, window=15, stride=5)
        assert a.mean_deg == pytest.approx(slope, abs=0.1)
        assert a.fractions.sum() == pytest.approx(1.0)
    # NaN points and an empty mask give no fit
    assert np.isnan(leaf_angles(pts, np.zeros_like(mask)).mean_deg)


def test_leaf_angles_with_depth_noise_along_the_rays():
    """A 30° plane seen at 1.4 m through a pinhole (1-mm pixels), stereo-like errors: 3 mm
    (sigma_z ~ z^2 sigma_d / (b f) at 0.12 px for the thesis pair) along each viewing ray,
    white, seed 0. Total least squares on 7-px windows tilts towards vertical (the cloud is
    longer along the ray than across the +-3-px window); least squares along the ray keeps
    an unbiased gradient, so its mean angle only carries the small positive bias of the
    norm of a noisy gradient (per-component sd 3 mm / (2 mm * 7) ~ 0.2 -> ~+2°)."""
    H, W, f, z0 = 200, 200, 1400.0, 1.4
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.stack([(u - W / 2) / f, (v - H / 2) / f, np.ones_like(u)], -1)
    t = np.tan(np.radians(30.0))
    # plane z = z0 + t y  <=>  ray depth s: s (1 - t r_y) = z0
    s = z0 / (1.0 - t * rays[..., 1])
    rng = np.random.default_rng(0)
    noisy = s + rng.normal(0.0, 0.003, s.shape)
    pts = (rays * noisy[..., None]).astype(np.float32)
    mask = np.ones((H, W), bool)
    tls = leaf_angles(pts, mask, 7, 0.5, 4, max_step_m=None, fit="tls")
    ols = leaf_angles(pts, mask, 7, 0.5, 4, max_step_m=None, fit="ray_ols")
    exact = leaf_angles((rays * s[..., None]).astype(np.float32), mask, 7, 0.5, 4)
    assert exact.mean_deg == pytest.approx(30.0, abs=0.05) and exact.agreement > 0.999
    assert ols.mean_deg == pytest.approx(30.0, abs=3.0)  # measured 31.1
    assert tls.mean_deg > 45.0  # measured 71
    # one plane: every window shares the true inclination; white noise only adds to the
    # spread, and the agreement is the share of the true inclination in it
    assert 0.3 < ols.agreement < 0.95  # measured 0.81
    # a horizontal plane with the same noise: the inclinations are noise only
    flat = (rays * (z0 + rng.normal(0.0, 0.003, s.shape))[..., None]).astype(np.float32)
    assert abs(leaf_angles(flat, mask, 7, 0.5, 4, max_step_m=None).agreement) < 0.1  # 0.006


def test_range_clamped_to_width_and_tiny_grid_rejected():
    rng = np.random.default_rng(5)
    base = cv2.GaussianBlur(rng.random((64, 120)).astype(np.float32), (0, 0), 1.0)
    base = np.clip((base - base.min()) / np.ptp(base) * 255, 0, 255).astype(np.uint8)
    left, right = base[:, :80], base[:, 4:84]  # 80 px wide; left x matches right x - 4
    # a 96-px range on an 80-px grid made OpenCV fail ("Insufficient memory"): clamped
    res = compute_disparity(left, right, StereoParams(block_size=5, fill="none"))
    assert res.clamped and res.num_disparities == 80 and res.requested_num_disparities == 96
    assert np.nanmedian(res.raw) == pytest.approx(4.0, abs=0.25)
    # padding: the left band (x < range) is matched too
    assert np.isfinite(res.raw[:, 8:40]).mean() > 0.8
    with pytest.raises(StereoInputError) as exc:
        compute_disparity(left[:, :12], right[:, :12], StereoParams(block_size=5))
    assert exc.value.reason == "image_too_small"


def test_height_descriptors_ignore_implausible_heights():
    """A mismatch far behind the ground (height -5 m) on 1 pixel in 500 would pull the mean
    down by 1 cm; with the ground known only plausible heights count."""
    from phenofuse.stereo.descriptors import height_traits

    h = np.full((50, 100), 0.2, np.float32)
    h.flat[::500] = -5.0
    plant = np.ones(h.shape, bool)
    raw = height_traits(h, plant)
    assert raw["height_mean"][0] == pytest.approx(0.2 - 5.2 / 500, abs=1e-4)
    t = height_traits(h, plant, ground_distance_m=1.6)
    assert t["height_mean"][0] == pytest.approx(0.2, abs=1e-6)
    assert t["height_median"][0] == pytest.approx(0.2, abs=1e-6)
    assert t["plausible_height_pct"][0] == pytest.approx(99.8)


def test_a_soil_mode_in_front_of_the_plants_is_not_the_ground():
    """Bright ears missed by the plant mask form a 'soil' mode inside the canopy: the ground
    must lie behind (nearly) all plant depths."""
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.8, 1.3, (100, 100)).astype(np.float32)  # plants
    soil = np.zeros(depth.shape, bool)
    soil[:10] = True
    depth[:10] = rng.normal(0.95, 0.002, (10, 100))  # "soil" at ear depth
    g, method = estimate_ground_distance(depth, soil)
    assert method == "depth_p99" and g > 1.25
    depth[:10] = rng.normal(1.6, 0.002, (10, 100))  # real soil behind the plants
    g, method = estimate_ground_distance(depth, soil)
    assert method == "soil_mode" and g == pytest.approx(1.6, abs=0.003)
