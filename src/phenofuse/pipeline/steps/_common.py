"""Small helpers shared by the step modules (reading products of the frame)."""

from __future__ import annotations

import numpy as np

from phenofuse.pipeline.framework import StepContext
from phenofuse.qc import Qc
from phenofuse.radiometry import BandSpec, RadiometryUnavailable


def band_specs(ctx: StepContext) -> tuple[list[BandSpec], list[Qc]]:
    """Band descriptions of the capture's mono cameras that have a response curve (each
    camera read is recorded; filter curves are resolved against rig.toml's folder)."""
    bands, qc = [], []
    rig = ctx.rig
    base = rig.source.parent if rig.source is not None else None
    for name in rig.bands():
        if not ctx.capture.has(name):
            continue
        try:
            bands.append(BandSpec.from_camera(name, ctx.camera(name), base_dir=base))
        except RadiometryUnavailable as exc:
            qc.append(Qc(exc.reason, str(exc)))
    return bands, qc


def crop(image: np.ndarray, box: list[int] | None) -> np.ndarray:
    """``image[y0:y1, x0:x1]`` for ``box = [x0, y0, x1, y1]`` (the image itself for None)."""
    if box is None:
        return image
    x0, y0, x1, y1 = box
    return image[y0:y1, x0:x1]


def frame_crop(ctx: StepContext) -> list[int] | None:
    """The crop of the registered master frame, when the register step ran."""
    meta = ctx.upstream_meta.get("register")
    return None if meta is None else meta.get("crop")


def brf_stack(ctx: StepContext) -> np.ndarray:
    """The brf step's pages as an H x W x C stack."""
    return np.stack(ctx.product("brf"), axis=-1)
