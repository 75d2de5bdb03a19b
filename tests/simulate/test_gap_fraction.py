"""The simulated canopy's gap fraction against Beer-Lambert, and its leaf-area accounting.

Beer-Lambert (Monsi & Saeki 1953) at nadir: P0 = exp(−G Ω LAI) with the leaf projection
G ≈ 0.5 and the clumping index Ω ≈ 0.6-0.9 of wheat rows (Nilson 1971), i.e. an apparent
G·Ω of 0.3-0.45. Before the canopy was made erect and clumped (docs/simulator.md, "Gap
fraction") it was 0.5-0.7: P0 = 0.14 at LAI 2.82 (band 0.28-0.43), 0.025 at LAI 5.33
(band 0.09-0.20).
"""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.simulate import scene as sc
from phenofuse.simulate.acquire import scene_extent
from phenofuse.simulate.campaign import full_rig
from phenofuse.simulate.crop import crop_state, tt_from_bbch
from phenofuse.simulate.gap import leaf_area_stats, nadir_gap_fraction
from phenofuse.simulate.params import SceneParams

#: the master camera's footprint on the soil (m), half width x half height: the window
HALF = (0.55, 0.445)


def _plot_sd(p0: float, g_omega: float, crop) -> float:
    """Sampling sd of P0 measured in one plot window (see the test's docstring)."""
    area = 4 * HALF[0] * HALF[1]
    m = crop.shoot_density / crop.plant_density  # shoots per plant, 1 + Poisson(m - 1)
    cv_lai = np.sqrt((1 + (m - 1) / m**2) / (crop.plant_density * area))
    return p0 * g_omega * crop.lai * cv_lai


@pytest.mark.parametrize(
    ("bbch", "nitrogen", "lai"),
    [(30, (100, 80, 80), 1.30), (55, (0, 0, 0), 2.82), (65, (60, 60, 60), 5.33)],
)
def test_nadir_gap_fraction_follows_beer_lambert(bbch, nitrogen, lai):
    """P0 at nadir within the Beer-Lambert band of G·Ω 0.3-0.45, widened by 2 sampling sd.

    The measurement is the share of vertical rays (θ = 0, the geometry of the formula; a
    5 mm grid, 39 000 rays) that reach the soil over the master camera's soil footprint
    (1.10 x 0.89 m) of one capture position, built as ``simulate_capture`` builds it. Its
    sampling error is that of one plot, not of the rays: the binomial sd of 39 000 rays is
    < 0.003 (< 0.01 with rays correlated over a leaf width), but the window holds only
    ~270 plants (Poisson, 275 m⁻²) of 1 + Poisson(m − 1) shoots each (m shoots per plant),
    so its leaf area has a CV of sqrt((1 + (m − 1)/m²) / N_plants) ≈ 6.5 % and
    σ(P0) ≈ P0 G·Ω LAI CV (evaluated at each band edge: 0.015-0.024). Over 10 seeds the
    measured sd was 0.024, 0.023 and 0.021 at these three levels (predicted 0.021, 0.024,
    0.018), their mean G·Ω 0.38, 0.38 and 0.39, and every seed inside the band.
    """
    crop = crop_state(tt_from_bbch(bbch), nitrogen, "32-39-65")
    assert crop.lai == pytest.approx(lai, abs=0.01)
    p = SceneParams()
    extent = scene_extent(full_rig("thesis"), p.camera_height_m, p.margin_m)
    scene = sc.build_scene(crop, extent, p, seed=0)
    p0 = nadir_gap_fraction(scene, half_size=HALF, step=0.005)
    lo, hi = np.exp(-0.45 * crop.lai), np.exp(-0.30 * crop.lai)
    lo_tol, hi_tol = 2 * _plot_sd(lo, 0.45, crop), 2 * _plot_sd(hi, 0.30, crop)
    assert lo - lo_tol <= p0 <= hi + hi_tol, (
        f"LAI {crop.lai:.2f}: P0 {p0:.3f}, apparent G·Ω {-np.log(p0) / crop.lai:.2f}; "
        f"band {lo:.3f}-{hi:.3f} (± {lo_tol:.3f} / {hi_tol:.3f})"
    )


@pytest.mark.parametrize("bbch", [30, 65])
def test_leaf_mesh_area_is_the_crop_lai(bbch):
    """The leaf triangles hold the drawn leaf areas, and those sum to the crop's LAI.

    Per leaf, the mesh area equals ``Scene.leaf_area`` within 0.1 % (the width is scaled to
    it; the twist makes the triangle area not exactly linear in the width). Over the scene
    the drawn areas are n_shoots x LAI / shoot density up to the leaf-size draw (sd 15 %
    per leaf, clipped at 0.5-1.6; sd 7.6 % per shoot): over 700-1 000 shoots its mean is
    within 1 % (3.5 sd).
    """
    crop = crop_state(tt_from_bbch(bbch), (60, 60, 60), "32-39-65")
    extent = (-0.6, 0.6, -0.6, 0.6)
    scene = sc.build_scene(crop, extent, SceneParams(), seed=3)
    leaf = scene.face_organ == sc.LEAF
    mesh = np.bincount(scene.face_object[leaf], scene.face_areas()[leaf])
    np.testing.assert_allclose(mesh, scene.leaf_area, rtol=1e-3)
    n_leaf = 4 if crop.bbch < 51 else 3
    n_shoots = len(scene.leaf_area) / n_leaf
    expected = n_shoots * crop.lai / crop.shoot_density
    assert scene.leaf_area.sum() == pytest.approx(expected, rel=0.01)
    stats = leaf_area_stats(scene)
    assert stats.lai_mesh == pytest.approx(scene.leaf_area.sum() / 1.44, rel=1e-3)
    # an erect canopy: G(0) between 0.4 and 0.65 (0.5 = spherical leaf angles)
    assert 0.4 <= stats.g0 <= 0.65
