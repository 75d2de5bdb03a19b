"""Shared synthetic stereo scene (rendered once per session: ~10 s at 2560 x 2048)."""

from __future__ import annotations

import numpy as np
import pytest

from phenofuse.stereo import synthetic as syn


@pytest.fixture(scope="session")
def thesis_scene():
    """The thesis pair looking at :func:`phenofuse.stereo.synthetic.demo_scene` from 1.6 m.

    Returns a dict: ``left``, ``right`` (uint16 12-bit RGB), ``left_cam``, ``right_cam``,
    ``labels`` (left grid), ``truth_depth`` (m, left camera frame), ``ground`` (1.6 m).
    """
    D = 1.6
    left_cam, right_cam = syn.thesis_pair()
    patches = syn.demo_scene(D)
    tex = syn.random_texture(2048, seed=1)
    il, pts, labels = syn.render(left_cam, patches, tex)
    ir, _, _ = syn.render(right_cam, patches, tex)
    left = syn.to_digital_numbers(il, 12, seed=1)
    right = syn.to_digital_numbers(ir, 12, seed=2)
    truth_depth = left_cam.to_camera(pts.reshape(-1, 3))[:, 2].reshape(labels.shape)
    return {
        "left": left,
        "right": right,
        "left_cam": left_cam,
        "right_cam": right_cam,
        "labels": labels,
        "truth_depth": truth_depth.astype(np.float32),
        "ground": D,
    }
