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

# every test here uses sim or renders its own quarter-size capture of all sensors (10-14 s)
pytestmark = pytest.mark.slow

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


@pytest.mark.parametrize(
    ("bbch", "cloudiness", "seed", "slave", "method", "reason"),
    [
        # thermal DFT locks on a wrong phase peak: measured 170 mm control-point error, 180 mm
        # deviation from the DDTM (51 thermal px) against a 67-mm parallax tolerance. The
        # earlier cases (thermal DFT 52 mm inside the former 60-px corner rule, seed 13;
        # cross-band ECC on 680 nm locking on the soil, seed 11) no longer occur in seeds
        # 0-15 of the field-like canopy (ECC 2.0-4.4 mm at BBCH 32); DFT's usual thermal
        # result at heading, 13-20 mm (DDTM 9 mm), is within the tolerance and accepted
        (65, 1.0, 4, "thermal", "dft", "deviation from DDTM"),
    ],
)
def test_implausible_refinements_fall_back(bbch, cloudiness, seed, slave, method, reason):
    """A gross refinement failure at quarter size is rejected and the DDTM used instead."""
    from phenofuse.calibrate.ddtm import geometric_ddtm
    from phenofuse.register import register_slave
    from phenofuse.register.methods import register_dft, register_ecc

    # all sensors: the capture (exposures, noise draws) depends on the rendered set
    cap = simulate_capture(stage_bbch=bbch, cloudiness=cloudiness, resolution_scale=0.25, seed=seed)
    cams = rig_cameras(cap.rig)
    full = {n: c.max_dn for n, c in cap.rig.cameras.items() if c.max_dn is not None}
    master, img = cap.images["ms800"], cap.images[slave]
    plant, _ = nir_plant_mask(master, full["ms800"])
    truth = cap.renders["ms800"].depth
    d = canopy_distance(truth, plant)
    P, Q, Z = correspondence_control_points(
        cap.correspondence[slave], cap.corr_visible[slave], truth, plant, n=300, seed=0
    )
    f = cams[slave].K[0, 0]
    # the refinement on its own: far off, and inside the former tolerance
    H0 = geometric_ddtm(cams[slave], cams["ms800"], d)
    out = (register_dft if method == "dft" else register_ecc)(master, img, H0)
    e_method = float(np.nanmean(control_point_error_mm(out.transform, P, Q, Z, f)))
    assert e_method > 50.0, e_method  # measured 170 mm
    # the stage: the truth depth gives the depth range (soil included: the widest, most
    # lenient parallax a stereo depth could give)
    kind = "thermal" if slave == "thermal" else "mono"
    p = RegistrationParams()
    r = register_slave(
        master,
        img,
        cams["ms800"],
        cams[slave],
        [method, "ddtm"],
        p,
        d,
        truth,
        slave,
        kind,
        full_scale=full.get(slave),
    )
    assert r.method == "ddtm"
    assert r.attempts[0].method == method and not r.attempts[0].ok
    assert r.attempts[0].reason.startswith(f"implausible: {reason}"), r.attempts[0]
    assert r.qc.startswith(f"fallback: {method}: implausible: {reason}"), r.qc
    e = float(np.nanmean(control_point_error_mm(r.transform, P, Q, Z, f)))
    assert e < 0.2 * e_method, (e, e_method)
