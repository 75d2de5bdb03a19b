"""Per-camera ear truth (simulate.truth.frame_ear_truth): an RGB ear detector is judged on
its own frame, not the master's."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.simulate import simulate_capture
from phenofuse.simulate.truth import capture_scalars, ears_truth, frame_ear_truth


@pytest.fixture(scope="module")
def heading():
    """BBCH 65 at 1/4 resolution, the RGB camera and the master rendered."""
    return simulate_capture(
        stage_bbch=65.0,
        resolution_scale=0.25,
        seed=7,
        sensors=["rgb_left", "ms800"],
        correspondence=False,
    )


def test_each_camera_counts_its_own_frame(heading):
    ears = ears_truth(heading)
    rgb, master = (frame_ear_truth(heading, c, ears) for c in ("rgb_left", "ms800"))
    # the RGB footprint is 1.28 x the master's (tan(hfov/2) tan(vfov/2): 0.1229 vs 0.0961)
    ratio = rgb["count_in_frame"] / master["count_in_frame"]
    print(rgb, master, f"in-frame ratio {ratio:.3f}")
    assert 1.1 < ratio < 1.5
    # visible ears include those cut by the frame edge whose centre lies outside (measured:
    # RGB 151 visible, 144 in frame); densities count centres, as Eq. 9's footprint does
    for t in (rgb, master):
        assert t["count_visible"] > 0 and t["count_in_frame"] > 0
    # the same scene, ears spread over the plot: the two frames' densities agree within
    # the sampling noise of ~150-200 ears (measured within 3 %)
    assert rgb["density_frame_m2"] == pytest.approx(master["density_frame_m2"], rel=0.15)
    assert 0.9 < rgb["ear_depth_m"] / master["ear_depth_m"] < 1.1


def test_summary_keeps_the_master_fields_and_adds_every_camera(heading):
    scalars, _ = capture_scalars(heading, "ms800")
    by_cam = scalars["ears_by_camera"]
    assert set(by_cam) == {"rgb_left", "ms800"}
    assert scalars["ear_count_in_frame"] == by_cam["ms800"]["count_in_frame"]
    assert scalars["ear_density_frame_m2"] == by_cam["ms800"]["density_frame_m2"]
    assert np.isfinite(by_cam["rgb_left"]["density_frame_m2"])
