"""Physics of the digital twin, checked with fixed seeds on small renders."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.geometry import PinholeCamera
from phenofuse.simulate import scene as sc
from phenofuse.simulate import simulate_capture
from phenofuse.simulate.acquire import render_rig, response, scene_extent
from phenofuse.simulate.light import light_at, sun_vector_rig
from phenofuse.simulate.params import SimulationParams
from phenofuse.simulate.render import ThermalInputs
from phenofuse.simulate.rig import thesis_rig
from phenofuse.simulate.targets import chessboard_texture, scene_with_target

SCALE = 0.15


@pytest.fixture(scope="module")
def heading_capture():
    """A capture at heading (ears, leaves, soil), clear sky."""
    return simulate_capture(
        stage_bbch=60,
        cloudiness=0.0,
        resolution_scale=SCALE,
        seed=3,
        sensors=["rgb_left", "rgb_right", "ms680", "ms800", "thermal"],
    )


@pytest.mark.slow
def test_stereo_disparity_matches_depth(heading_capture):
    """A left pixel at truth depth z reappears in the right image at x - b f / z, with the
    right camera's own ray-cast depth equal to z and the same noise-free DN."""
    cap = heading_capture
    rig = cap.rig
    left = PinholeCamera.from_config("rgb_left", rig.cameras["rgb_left"])
    right = PinholeCamera.from_config("rgb_right", rig.cameras["rgb_right"])
    b = float(np.linalg.norm(right.C - left.C))
    f = left.K[0, 0]
    zl = cap.renders["rgb_left"].depth
    H, W = zl.shape
    yy, xx = np.mgrid[0:H, 0:W]
    xr = xx - b * f / zl
    ok = np.isfinite(xr) & (xr >= 0) & (xr <= W - 1)
    xi = np.round(xr[ok]).astype(int)
    yi = yy[ok]
    same_face = cap.renders["rgb_right"].face[yi, xi] == cap.renders["rgb_left"].face[ok]
    # occlusions differ between the two views: most, not all, plant pixels are seen by both
    # (0.63 at this seed). Soil is left out: it is seen through gaps 0.8-1.6 m below the
    # canopy top, which the 50 mm baseline shifts behind leaves, so that 70 % of the soil
    # pixels are hidden from the other camera; with the field-like gap fraction (11 % soil
    # in the image at BBCH 60 instead of 2 %) they brought the all-pixel share to 0.595
    plant = cap.renders["rgb_left"].labels[ok] != sc.SOIL
    assert same_face[plant].mean() > 0.6
    zr = cap.renders["rgb_right"].depth[yi, xi][same_face]
    # same triangle at a rounded pixel: depth within the triangle's extent (< 5 mm)
    assert np.median(np.abs(zr - zl[ok][same_face])) < 0.002
    dl = cap.ideal_dn["rgb_left"][ok][same_face]
    dr = cap.ideal_dn["rgb_right"][yi, xi][same_face]
    rel = np.abs(dr - dl) / np.maximum(dl, 1)
    # Lambertian shading is view independent: same surface point -> same radiance
    # (rounding to the nearest pixel moves the point by < 0.5 px, hence the median)
    assert np.median(rel) < 0.02


@pytest.mark.slow
def test_dn_follows_radiometric_convention(heading_capture):
    """DN = c1 * rho_eff * E_band * t / pi within shot + read + quantisation noise."""
    cap = heading_capture
    p = SimulationParams().sensor
    for name in ("ms800", "ms680", "rgb_left"):
        cfg = cap.rig.cameras[name]
        refl = cap.renders[name].reflectance
        h = refl * cap.e_band[name][None, None, :] * cap.exposures[name] / np.pi
        expected = response(h, cfg.response_coefficients)
        if expected.shape[-1] == 1:
            expected = expected[..., 0]
        dn = cap.images[name].astype(float)
        sel = (expected > 20) & (expected < 0.95 * cfg.max_dn)
        var = expected[sel] * cfg.max_dn / p.full_well_e + p.read_noise_dn**2 + 1 / 12
        z = (dn[sel] - expected[sel]) / np.sqrt(var)
        # standardised residuals of a correct noise model: mean 0, sd 1 (n > 10^4 pixels)
        assert abs(z.mean()) < 0.05, name
        assert 0.9 < z.std() < 1.1, name
        # and the exposure puts the bright end mid-to-high in the range, not saturated
        assert np.mean(cap.images[name] >= cfg.max_dn) < 0.01


def test_panel_target_renders_its_reflectance():
    """A sunlit level white panel target has rho_eff = its band reflectance (sky fully
    visible, cos(i) = cos(z)): the Lambertian convention of the BRF stage."""
    cap = simulate_capture(
        kind="panel", resolution_scale=0.2, seed=1, sensors=["ms800", "ms490"], correspondence=False
    )
    from phenofuse.simulate.spectra import WAVELENGTHS, band_integral, panel_reflectance

    for name in ("ms800", "ms490"):
        cfg = cap.rig.cameras[name]
        lo, hi = cfg.band_nm - cfg.bandwidth_nm / 2, cfg.band_nm + cfg.bandwidth_nm / 2
        e = cap.light.global_horizontal
        rho = band_integral(WAVELENGTHS, panel_reflectance("white") * e, lo, hi) / band_integral(
            WAVELENGTHS, e, lo, hi
        )
        r = cap.renders[name].reflectance[..., 0]
        lab = cap.renders[name].labels
        white = (lab == 5) & (np.abs(r - rho) < 0.1) & cap.renders[name].sunlit
        assert white.sum() > 50
        # < 0.5 %: only the 1-nm channel weights vs the exact band integral differ
        assert abs(np.median(r[white]) / rho - 1) < 0.005


def test_shadows_where_sun_ray_is_blocked():
    """A plate held over flat soil: soil pixels are shaded exactly where the ray towards
    the sun meets the plate (analytic ray-plane test)."""
    p = SimulationParams()
    p.scene.soil_roughness_m = 0.0
    p.scene.clods_per_m2 = 0.0
    rig = thesis_rig(0.2, sensors=["ms800"])
    import pandas as pd

    when = pd.Timestamp("2021-06-10 15:30", tz="Europe/Brussels")
    light = light_at(when, 50.551, 4.746, 160.0, 0.0)
    extent = scene_extent(thesis_rig(1.0), 1.6, 0.25)
    tex, names, rhos = chessboard_texture(5, (9, 6), 40.0)
    scene = scene_with_target(
        tex, names, rhos, extent, p.scene, distance_m=1.2, centre_xy=(-0.1, 0.0)
    )
    th = ThermalInputs(20.0, 1.0, 0.1, 0.0, 0.2)
    cap = render_rig(
        rig,
        scene,
        light,
        p.sensor,
        p.light,
        th,
        0.0,
        np.random.default_rng(0),
        correspondence=False,
    )
    r = cap.renders["ms800"]
    soil = r.labels == sc.SOIL
    pts = r.points[soil].astype(float)
    s = sun_vector_rig(light, 0.0)
    R, c = scene.target_pose
    n = R[:, 2]
    t = ((c - pts) @ n) / (s @ n)
    q = pts + t[:, None] * s[None, :]
    local = (q - c) @ R
    x0, y0 = tex.origin_mm
    hgt, wid = tex.image.shape
    inside = (
        (t > 0)
        & (local[:, 0] * 1000 >= x0)
        & (local[:, 0] * 1000 <= x0 + wid * tex.mm_per_texel)
        & (local[:, 1] * 1000 >= y0)
        & (local[:, 1] * 1000 <= y0 + hgt * tex.mm_per_texel)
    )
    assert inside.sum() > 100  # the shadow is in view
    agree = inside == ~r.sunlit[soil]
    assert agree.mean() > 0.999
    # shaded soil only gets sky light: darker than sunlit soil at 800 nm
    refl = r.reflectance[..., 0][soil]
    assert np.median(refl[inside]) < 0.5 * np.median(refl[~inside])


@pytest.mark.slow
def test_seeds_are_deterministic():
    """Same seed -> identical images and truth; another seed -> another canopy."""
    kw = dict(
        stage_bbch=39, resolution_scale=0.08, sensors=["ms800", "thermal"], correspondence=False
    )
    a = simulate_capture(seed=5, **kw)
    b = simulate_capture(seed=5, **kw)
    c = simulate_capture(seed=6, **kw)
    assert np.array_equal(a.images["ms800"], b.images["ms800"])
    assert np.array_equal(a.images["thermal"], b.images["thermal"])
    assert np.array_equal(a.renders["ms800"].labels, b.renders["ms800"].labels)
    assert not np.array_equal(a.renders["ms800"].labels, c.renders["ms800"].labels)


@pytest.mark.slow
def test_thermal_sunlit_leaves_warmer(heading_capture):
    """Sunlit leaves are warmer than shaded leaves; the thermal image is °C float32."""
    r = heading_capture.renders["thermal"]
    img = heading_capture.images["thermal"]
    assert img.dtype == np.float32
    leaf = r.labels == sc.LEAF
    assert (
        np.median(r.temperature[leaf & r.sunlit]) > np.median(r.temperature[leaf & ~r.sunlit]) + 1.0
    )
    # apparent temperature close to the true one for emissivity 0.98 vs assumed 0.98
    assert np.median(np.abs(img[leaf] - r.temperature[leaf])) < 0.3


@pytest.mark.slow
def test_red_edge_follows_chlorophyll():
    """More nitrogen -> more chlorophyll -> lower leaf BRF at 720 nm (PROSPECT red edge)."""
    kw = dict(
        stage_bbch=39,
        resolution_scale=0.1,
        seed=2,
        sensors=["ms720", "ms800"],
        correspondence=False,
    )
    low = simulate_capture(nitrogen=(0, 0, 0), **kw)
    high = simulate_capture(nitrogen=(105, 105, 105), **kw)

    def leaf720(cap):
        r = cap.renders["ms720"]
        m = (r.labels == sc.LEAF) & r.sunlit
        return np.median(r.reflectance[..., 0][m])

    assert leaf720(high) < leaf720(low) - 0.02
