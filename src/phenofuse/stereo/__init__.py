"""Stereo depth, height and 3-D descriptors of the RGB pair (docs/methods/stereo.md, thesis Ch. IV).

Public API: :func:`stereo_capture` (one capture, what the pipeline step calls),
:func:`rectify_pair`, :func:`compute_disparity`, :func:`depth_from_disparity`,
:func:`left_points`, :func:`height_map`, :func:`height_traits`, :func:`leaf_angles`,
:class:`StereoParams`, :class:`StereoInputError`.

Names are imported lazily, so that ``import phenofuse.stereo`` alone does not load OpenCV.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "StereoResult": "measure",
    "stereo_capture": "measure",
    "depth_from_disparity": "depth",
    "estimate_ground_distance": "depth",
    "height_map": "depth",
    "left_points": "depth",
    "LeafAngles": "descriptors",
    "height_traits": "descriptors",
    "leaf_angles": "descriptors",
    "DisparityResult": "disparity",
    "bad_pixel_rate": "disparity",
    "compute_disparity": "disparity",
    "to_8bit_pair": "disparity",
    "yun_fill": "disparity",
    "StereoInputError": "errors",
    "StereoParams": "phenofuse.params.stereo",
    "Rectification": "rectify",
    "rectify_pair": "rectify",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        where = _EXPORTS[name]
        module = importlib.import_module(where if "." in where else f"phenofuse.stereo.{where}")
        return getattr(module, name)
    raise AttributeError(f"module 'phenofuse.stereo' has no attribute {name!r}")
