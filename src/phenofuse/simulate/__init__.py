"""The digital twin: synthetic campaigns of the thesis rig (or another simulated rig, ``rig=``)
over wheat, with ground truth.

Public API
----------
simulate_campaign(out_dir, preset="small", seed=0, rig="thesis", **overrides) -> Path
    Write a campaign folder (data contract of docs/data-format.md) plus ``truth/``; returns the path
    of ``campaign.toml``.
simulate_capture(stage_bbch=65, cloudiness=0, resolution_scale=0.25, seed=0, ...)
    Render ONE capture in memory (images, exposures, per-camera truth, correspondences).
SimulationParams
    Every parameter (scene, light, sensor, campaign, calibration).

See ``docs/simulator.md``.
"""

from phenofuse.simulate.acquire import CaptureResult
from phenofuse.simulate.api import simulate_capture
from phenofuse.simulate.campaign import preset_params, simulate_campaign
from phenofuse.simulate.params import SimulationParams

__all__ = [
    "simulate_campaign",
    "simulate_capture",
    "preset_params",
    "SimulationParams",
    "CaptureResult",
]
