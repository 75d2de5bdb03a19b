"""Registration on one small simulated capture of the thesis rig (1.6 m, BBCH 32, sunny).

Truth comes from the simulator: the master's truth depth and the dense master -> slave pixel
correspondence of each slave (``CaptureResult.correspondence`` / ``corr_visible``).
"""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.geometry import rig_cameras
from phenofuse.register import RegistrationParams, canopy_distance, register_capture
from phenofuse.register.qa import control_point_error_mm, correspondence_control_points
from phenofuse.segment.plant import nir_plant_mask
from phenofuse.simulate import simulate_capture

MONO = ["ms490", "ms550", "ms680", "ms720", "ms900"]


@pytest.fixture(scope="session")
def sim():
    """Quarter-size capture (320 x 256 master), all sensors, seed 1 (~4 s)."""
    cap = simulate_capture(stage_bbch=32, cloudiness=0.0, resolution_scale=0.25, seed=1)
    cams = rig_cameras(cap.rig)
    full = {n: c.max_dn for n, c in cap.rig.cameras.items() if c.max_dn is not None}
    plant, _ = nir_plant_mask(cap.images["ms800"], full["ms800"])
    return cap, cams, full, plant


def _errors(sim, strategy: str, depth=None, distance_m=None) -> dict[str, float]:
    """Mean control-point error (mm) per mono slave for one strategy."""
    cap, cams, full, plant = sim
    truth = cap.renders["ms800"].depth
    res = register_capture(
        cap.images["ms800"],
        {s: cap.images[s] for s in MONO},
        cams,
        RegistrationParams(strategy=strategy),
        depth=depth,
        distance_m=canopy_distance(truth, plant) if distance_m is None else distance_m,
        full_scale=full,
    )
    out = {}
    for s in MONO:
        P, Q, Z = correspondence_control_points(
            cap.correspondence[s], cap.corr_visible[s], truth, plant, n=300, seed=0
        )
        e = control_point_error_mm(res.slaves[s].transform, P, Q, Z, cams[s].K[0, 0])
        out[s] = float(np.nanmean(e))
    return out


def test_depth_strategy_truth_depth_submillimetre(sim):
    # With the truth depth the per-pixel warp is exact up to the bilinear sampling of the
    # depth map and float32 ray arithmetic (measured ~0.00 mm); 1 mm is ~0.3 px at the
    # quarter-size GSD (~3 mm/px), while the DDTM plane model is off by ~2.5 mm.
    cap = sim[0]
    err = _errors(sim, "depth", depth=cap.renders["ms800"].depth)
    assert all(v <= 1.0 for v in err.values()), err


def test_fast_beats_ddtm(sim):
    # At the nominal 1.6 m camera-soil distance (no stereo distance) the DDTM plane is
    # ~0.17 m behind the canopy: measured mean 4.3 mm (DDTM) vs 2.1 mm ("fast": ECC on top of
    # the DDTM, falling back to it; ms680 falls back). Requiring fast < 0.75 x DDTM leaves
    # margin for ECC's seed-to-seed variation while still failing if ECC does not correct the
    # plane error.
    fast = _errors(sim, "fast", distance_m=1.6)
    ddtm = _errors(sim, "real-time", distance_m=1.6)
    assert np.mean(list(fast.values())) < 0.75 * np.mean(list(ddtm.values())), (fast, ddtm)
    assert fast["ms900"] < 0.75 * ddtm["ms900"], (fast, ddtm)


def test_fast_close_to_ddtm_at_canopy_distance(sim):
    # With the exact canopy distance the DDTM is already ~1.3 mm (vegetative canopy, nearly
    # one plane): ECC, which fits one homography to soil and plants, does not improve on it
    # (measured 1.38 vs 1.33 mm) but must not degrade it by more than 15 %.
    fast = _errors(sim, "fast")
    ddtm = _errors(sim, "real-time")
    assert np.mean(list(fast.values())) < 1.15 * np.mean(list(ddtm.values())), (fast, ddtm)
