"""Per-organ statistics on the registration's fused products (thesis Ch. VI §5.5).

Organ masks (not ``image``) are intersected with the common eroded plant mask — the pixels
every aligned band sees, away from plant edges where a residual misregistration mixes soil
and leaf — and the BRF stack is averaged over the fusion window on those pixels.
"""

from __future__ import annotations

import numpy as np


def fused_organ_inputs(
    stack: np.ndarray,
    masks: dict[str, np.ndarray],
    fused_mask: np.ndarray,
    window_px: int,
    min_organ_pixels: int,
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The stack and organ masks for per-organ statistics on the fused products.

    Parameters
    ----------
    stack
        H x W x C BRF stack of the master frame.
    masks
        Organ name -> H x W boolean mask (``image`` is left as it is).
    fused_mask
        H x W common eroded plant mask of the registration.
    window_px
        Averaging window of the fusion (px); 1 = none.
    min_organ_pixels
        An organ left with fewer pixels keeps its own mask.

    Returns
    -------
    stack, masks
        The (window-averaged) stack and the organ masks within the fused mask.
    """
    from phenofuse.register.fusion import local_mean

    if window_px > 1:
        stack = local_mean(stack, fused_mask, window_px)
    out = dict(masks)
    for organ, m in masks.items():
        if organ == "image":
            continue
        common = m & fused_mask
        if np.count_nonzero(common) >= min_organ_pixels:
            out[organ] = common
    return stack, out
