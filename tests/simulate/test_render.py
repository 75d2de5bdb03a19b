"""The fast paths of the renderer give the results of the straightforward ones."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

import phenofuse.simulate.acquire as capture_mod
from phenofuse.geometry import PinholeCamera
from phenofuse.simulate import simulate_capture
from phenofuse.simulate.acquire import scene_extent
from phenofuse.simulate.crop import crop_state, tt_from_bbch
from phenofuse.simulate.light import light_at, sun_vector_rig
from phenofuse.simulate.params import SimulationParams
from phenofuse.simulate.render import Tracer, camera_rays, swept_frustum_faces
from phenofuse.simulate.rig import thesis_rig
from phenofuse.simulate.scene import build_scene


@pytest.fixture(scope="module")
def canopy():
    """A heading canopy, its rest positions and the same canopy swayed by the wind."""
    p = SimulationParams()
    extent = scene_extent(thesis_rig(1.0), p.scene.camera_height_m, p.scene.margin_m)
    crop = crop_state(tt_from_bbch(60), (60.0, 60.0, 60.0), "32-39-65")
    scene = build_scene(crop, extent, p.scene, seed=11, wind_speed_m_s=3.0)
    return scene, scene.positions_at(0.15)


def test_camera_rays_match_pinhole_model():
    """The separable float32 ray grid equals PinholeCamera.rays of every pixel centre."""
    rig = thesis_rig(0.1)
    for name in ("ms550", "thermal", "rgb_right"):
        cam = PinholeCamera.from_config(name, rig.cameras[name])
        ref = cam.rays(cam.pixel_grid(), undistort=False)
        fast = camera_rays(cam, distort=False)
        assert fast.dtype == np.float32 and fast.shape == ref.shape
        # float32 rounding of unit vectors: a few 1e-7
        assert np.abs(fast - ref).max() < 1e-6


@pytest.mark.slow
@pytest.mark.parametrize("when", ["2021-06-10 12:30", "2021-04-02 09:15"])
def test_culled_scene_gives_the_same_hits_and_shadows(canopy, when):
    """The swept-frustum subset of the faces answers the thermal camera's first hits and
    shadow rays exactly as the whole scene does (high and low sun)."""
    scene, pos = canopy
    rig = thesis_rig(0.25)
    cam = PinholeCamera.from_config("thermal", rig.cameras["thermal"])
    light = light_at(pd.Timestamp(when, tz="Europe/Brussels"), 50.551, 4.746, 160.0, 0.0)
    sun = sun_vector_rig(light, 0.0)
    ids = swept_frustum_faces([cam], pos, scene.faces, sun, distort=False)
    # the culling does something: the thermal view is a fraction of the scene
    assert 0.05 < len(ids) / scene.n_faces < 0.8
    full = Tracer(pos, scene.faces)
    cut = Tracer(pos, scene.faces, ids)
    d = camera_rays(cam, distort=False)
    f_full, t_full, *_ = full.intersect(cam.C, d)
    f_cut, t_cut, *_ = cut.intersect(cam.C, d)
    assert np.array_equal(f_full, f_cut)
    assert np.array_equal(t_full, t_cut)
    hit = f_full >= 0
    p = cam.C.astype(np.float32) + d[hit] * t_full[hit, None]
    o = p + 2e-4 * sun.astype(np.float32)  # just off the surface towards the sun
    shade_full = full.occluded(o, sun)
    shade_cut = cut.occluded(o, sun)
    assert 0.05 < shade_full.mean() < 0.95  # a mix of lit and shaded points
    assert np.array_equal(shade_full, shade_cut)


@pytest.mark.slow
def test_thread_count_does_not_change_the_capture(monkeypatch):
    """Same seed -> identical images and truth whether the capture runs on 1 or 3 threads
    (every camera draws its noise from its own generator)."""
    kw = dict(
        stage_bbch=65,
        resolution_scale=0.06,
        seed=8,
        sensors=["rgb_left", "rgb_right", "ms800", "ms900", "thermal"],
    )
    monkeypatch.setattr(capture_mod, "_workers", lambda: 1)
    a = simulate_capture(**kw)
    monkeypatch.setattr(capture_mod, "_workers", lambda: 3)
    b = simulate_capture(**kw)
    for n in kw["sensors"]:
        assert np.array_equal(a.images[n], b.images[n]), n
        assert np.array_equal(a.renders[n].labels, b.renders[n].labels), n
        assert np.array_equal(a.renders[n].sunlit, b.renders[n].sunlit), n
        assert a.exposures[n] == b.exposures[n], n
    for n in a.correspondence:
        assert np.array_equal(a.correspondence[n], b.correspondence[n], equal_nan=True), n
        assert np.array_equal(a.corr_visible[n], b.corr_visible[n]), n
    # the stereo pair shares the left camera's auto-exposure
    assert a.exposures["rgb_right"] == a.exposures["rgb_left"]


def test_leaf_texture_is_fixed_to_the_tissue(canopy):
    """The leaf texture has mean 1 and the configured sd, depends only on (leaf, s, w) so
    every camera sees the same pattern, differs between leaves, and is off at contrast 0."""
    import dataclasses

    scene, _ = canopy
    rng = np.random.default_rng(0)
    n = 200_000
    leaf = rng.integers(0, len(scene.leaf_length), n)
    uv = np.column_stack([rng.uniform(0, 1, n), rng.uniform(-1, 1, n)]).astype(np.float32)
    t = scene.leaf_texture(leaf, uv)
    c = scene.leaf_texture_contrast
    assert c == SimulationParams().scene.leaf_texture_contrast > 0
    assert np.mean(t) == pytest.approx(1.0, abs=0.003)
    assert np.median(t) == pytest.approx(1.0, abs=0.005)  # symmetric: organ medians kept
    assert np.std(t) == pytest.approx(c, rel=0.1)
    assert np.all(np.abs(t - 1) <= 3 * c + 1e-6)
    np.testing.assert_array_equal(scene.leaf_texture(leaf, uv), t)  # no state, no RNG
    other = scene.leaf_texture((leaf + 1) % len(scene.leaf_length), uv)
    assert abs(np.corrcoef(t, other)[0, 1]) < 0.05
    flat = dataclasses.replace(scene, leaf_texture_contrast=0.0)
    np.testing.assert_array_equal(flat.leaf_texture(leaf, uv), 1.0)


@pytest.mark.slow
def test_awns_are_ear_tissue_but_not_the_ear_instance():
    """Awned ears: awn pixels are labelled ear (organ 3) but carry no ear_id, so boxes,
    masks and ear-top heights describe the spike, as wheat-head labels (GWHD) do."""
    from phenofuse.simulate.truth import ears_truth

    p = SimulationParams()
    p.scene.awns = True
    awned = simulate_capture(
        stage_bbch=75.0, cloudiness=0.0, resolution_scale=0.25, seed=3, params=p,
        sensors=["rgb_left"], correspondence=False,
    )  # fmt: skip
    r = awned.renders["rgb_left"]
    ear_tissue = r.labels == 3
    assert np.all(ear_tissue[r.ear_id >= 0])  # every instance pixel is ear tissue
    awn_px = ear_tissue & (r.ear_id < 0)
    assert awn_px.sum() > 0.1 * ear_tissue.sum()  # the awns: ear tissue outside instances
    scene = awned.scene
    spike = (scene.face_organ == 3) & (scene.face_object >= 0)
    awns = (scene.face_organ == 3) & (scene.face_object < -1)
    assert spike.any() and awns.any()
    # ear-top height from the spike: below the awn tips
    top = np.array([e["top_height_m"] for e in ears_truth(awned)])
    awn_top = scene.camera_height - scene.vertices[scene.faces[awns]][..., 2].min()
    assert top.max() < awn_top
