"""One stereo capture: from the raw RGB pair to depth, height and 3-D traits
(docs/methods/stereo.md)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from phenofuse.geometry import PinholeCamera
from phenofuse.params.stereo import StereoParams
from phenofuse.segment.plant import linearise_srgb, rgb_vegetation_mask
from phenofuse.stereo.depth import estimate_ground_distance, height_map, left_points
from phenofuse.stereo.descriptors import LeafAngles, Trait, height_traits, leaf_angles
from phenofuse.stereo.disparity import (
    DisparityResult,
    bin_image,
    compute_disparity,
    infer_bit_depth,
    to_8bit_pair,
)
from phenofuse.stereo.errors import StereoInputError
from phenofuse.stereo.rectify import Rectification, rectify_pair


@dataclass(frozen=True)
class StereoResult:
    """Products of one stereo capture, in the left camera's original pixel grid.

    Attributes
    ----------
    depth : numpy.ndarray
        float32 ``H x W`` depth along the left camera's optical axis (m), NaN = none.
    height : numpy.ndarray
        float32 ``H x W`` height above the ground (m), NaN = none.
    disparity : DisparityResult
        Disparity on the rectified (binned) grid, before and after filling.
    traits : dict
        Trait name -> (value, unit): ``height_median``, ``height_p75``, ``height_p95``,
        ``height_mean``, ``plausible_height_pct``, ``canopy_distance``, ``leaf_angle_mean``
        and ``ear_top_height`` when an ear mask is given; traits that cannot be computed are
        absent (and named in ``qc``).
    leaf_angles : LeafAngles
        Leaf zenith-angle distribution.
    ground_distance_m : float
        Camera-ground distance used (m).
    ground_method : str
        ``"config"``, ``"soil_mode"``, ``"nominal"`` (too little soil:
        ``ground_fallback_distance_m``) or ``"depth_p<percentile>"``.
    plant_mask_source : str
        ``"given"``, ``"exr_relative"`` (RGB Excess Red on relative reflectance, the
        camera's channel gains), ``"exr"`` (fixed threshold on digital numbers),
        ``"exr_otsu"`` (adaptive threshold) or ``"none"`` (every pixel); ``+yellow`` when
        yellow (senescent) tissue joins the green (``yellow_min_share`` of the image).
    plant_mask : numpy.ndarray
        Boolean ``H x W`` plant mask used for the traits.
    binning : int
        Binning factor used for matching.
    qc : list of str
        Short notes (``disparity_range_widened:64->96``, ``no_ear_mask``,
        ``leaf_angle_noise_dominated:0.17`` when neighbouring plane fits disagree, i.e. the
        depth is too noisy at the fit window's scale for the leaf angle to mean much...).
    """

    depth: np.ndarray
    height: np.ndarray
    disparity: DisparityResult
    traits: dict[str, Trait]
    leaf_angles: LeafAngles
    ground_distance_m: float
    ground_method: str
    plant_mask_source: str
    plant_mask: np.ndarray | None = None
    binning: int = 1
    qc: list[str] = field(default_factory=list)


def _check_inputs(left, right, left_cam: PinholeCamera, right_cam: PinholeCamera) -> None:
    for name, img in (("left", left), ("right", right)):
        if img is None:
            raise StereoInputError("missing_image", f"the {name} image of the pair is missing")
        a = np.asarray(img)
        if a.ndim not in (2, 3) or a.size == 0:
            raise StereoInputError("bad_shape", f"the {name} image has shape {a.shape}")
    ls, rs = np.asarray(left).shape, np.asarray(right).shape
    if ls[:2] != rs[:2]:
        raise StereoInputError("size_mismatch", f"left image is {ls}, right image {rs}")
    if (left_cam.height, left_cam.width) != tuple(ls[:2]):
        raise StereoInputError(
            "camera_mismatch",
            f"images are {ls[1]}x{ls[0]} px but the left camera is "
            f"{left_cam.width}x{left_cam.height} px",
        )


def effective_binning(binning: int, width: int, min_width: int) -> int:
    """Binning factor actually used: ``binning`` lowered (down to 1) while the binned width
    would be below ``min_width`` px (0 = never lowered)."""
    b = max(1, int(binning))
    while b > 1 and min_width > 0 and width // b < min_width:
        b -= 1
    return b


def stereo_capture(
    left: np.ndarray,
    right: np.ndarray,
    left_cam: PinholeCamera,
    right_cam: PinholeCamera,
    params: StereoParams | None = None,
    plant_mask: np.ndarray | None = None,
    ear_mask: np.ndarray | None = None,
    rectification: Rectification | None = None,
    channel_gains: Sequence[float] | None = None,
    srgb: bool = False,
) -> StereoResult:
    """Depth, height and 3-D traits of one stereo capture.

    Steps: > 8-bit to 8-bit conversion (contrast-preserving), rectification (Bouguet),
    binning, SGBM with range widening and left-right check, gap filling, depth and 3-D
    points mapped back to the left camera's original grid, ground distance (configuration
    or soil), height, traits.

    Parameters
    ----------
    left, right
        Raw images of the left and right cameras, ``H x W x 3`` (R, G, B) or ``H x W``, at
        native bit depth.
    left_cam, right_cam
        The calibrated cameras (their R, C give the pair's pose).
    params
        Stereo parameters; defaults when None.
    plant_mask
        Boolean ``H x W`` plant mask in the left grid; None = the RGB plant mask of the left
        image when it is RGB (green by Excess Red, and yellow senescent tissue once it covers
        ``params.yellow_min_share`` of the image), else every pixel.
    ear_mask
        Optional boolean ``H x W`` ear mask in the left grid (ear-top height; ears are left
        out of the leaf angles).
    rectification
        Precomputed :func:`rectify_pair` result (computed and cached otherwise).
    channel_gains
        The left camera's white-target response of R, G, B (``[cameras.*] channel_gains``):
        the Excess Red mask is then computed on relative reflectance with the fixed
        threshold; None = adaptive threshold (:func:`~phenofuse.segment.plant.rgb_plant_mask`).
    srgb
        The left image is sRGB-encoded (a JPEG): it is linearised for the plant mask, whose
        chromaticity thresholds hold on linear values.

    Returns
    -------
    StereoResult

    Raises
    ------
    StereoInputError
        Missing image, shape or size mismatch, blank image, unusable pair geometry, or no
        match at all; ``reason`` names the case.
    """
    params = StereoParams() if params is None else params
    _check_inputs(left, right, left_cam, right_cam)
    qc: list[str] = []
    rect = rectification or rectify_pair(left_cam, right_cam, params.rectify_alpha)
    bit_depth = params.bit_depth or infer_bit_depth(left)
    l8, r8 = to_8bit_pair(
        left, right, bit_depth, params.contrast_low_pct, params.contrast_high_pct, params.tone
    )
    rl, rr = rect.rectify(l8, r8)
    b = effective_binning(params.binning, rl.shape[1], params.min_matching_width_px)
    valid = rect.valid_mask()
    if b > 1:
        rl, rr = bin_image(rl, b), bin_image(rr, b)
        valid = bin_image(valid.astype(np.uint8) * 255, b) == 255

    img = np.asarray(left)
    soil_ambiguous = False
    if plant_mask is not None:
        plant = np.asarray(plant_mask, bool)
        if plant.shape != img.shape[:2]:
            raise StereoInputError(
                "size_mismatch", f"plant mask is {plant.shape}, left image {img.shape[:2]}"
            )
        mask_source = "given"
    elif img.ndim == 3 and img.shape[2] >= 3:
        rgb = linearise_srgb(img[..., :3], 255.0) if srgb else img[..., :3]
        vm = rgb_vegetation_mask(
            rgb,
            params.exr_threshold,
            channel_gains,
            params.exr_adaptive,
            params.exr_max_valley_ratio,
            params.yellow_blue_max,
            params.yellow_min_share,
        )
        # yellow joins once the canopy shows senescent tissue: before that the few "yellow"
        # pixels are mostly sunlit soil (BBCH 39: 2.5 % of the image, 7 % of it plant)
        ripening = params.yellow_blue_max > 0 and vm.yellow_share >= params.yellow_min_share
        plant = vm.mask if ripening else vm.green
        if ripening and vm.ambiguous:
            # ripe straw and pale ears have the colour of soil: their depths are not the ground
            soil_ambiguous = True
            qc.append(f"soil_colour_ambiguous:{vm.unresolved_share:.2f}")
        how = vm.threshold_method
        mask_source = {"otsu": "exr_otsu", "relative_reflectance": "exr_relative"}.get(how, "exr")
        mask_source += "+yellow" if ripening else ""
    else:
        plant = np.ones(img.shape[:2], bool)
        mask_source = "none"
        qc.append("no_plant_mask")

    disp = compute_disparity(rl, rr, params, bit_depth=bit_depth, valid_region=valid)
    if disp.clamped:
        qc.append(
            f"disparity_range_clamped:{disp.requested_num_disparities}->{disp.num_disparities}"
        )
    if disp.widened:
        qc.append(f"disparity_range_widened:{params.num_disparities}->{disp.num_disparities}")
    points = left_points(disp.disparity, rect, b)
    depth = np.ascontiguousarray(points[..., 2])

    if params.camera_ground_distance_m is not None:
        ground, method = float(params.camera_ground_distance_m), "config"
    else:
        soil = None if mask_source == "none" or soil_ambiguous else ~plant
        # matched (unfilled) depths: filling spreads the leaves' depth over the soil gaps
        raw_depth = left_points(disp.raw, rect, b)[..., 2] if disp.fill != "none" else depth
        ground, method = estimate_ground_distance(
            raw_depth,
            soil,
            params.min_soil_fraction,
            params.ground_fallback_percentile,
            params.ground_mode_bin_m,
            params.ground_mode_min_share,
        )
        if method != "soil_mode" and params.ground_fallback_distance_m is not None:
            ground, method = float(params.ground_fallback_distance_m), "nominal"
        if method != "soil_mode":
            qc.append(f"ground_distance:{method}")
    height = height_map(depth, ground)

    ears = None
    if ear_mask is not None:
        ears = np.asarray(ear_mask, bool)
        if ears.shape != depth.shape:
            raise StereoInputError("size_mismatch", f"ear mask is {ears.shape}, left {depth.shape}")
    traits = height_traits(
        height,
        plant,
        ear_mask=ears,
        depth=depth,
        ground_distance_m=ground,
        plausible_min_distance_m=params.plausible_min_distance_m,
        min_plant_pixels=params.min_plant_pixels,
        min_ear_pixels=params.min_ear_pixels,
    )
    leaf = plant if ears is None else plant & ~ears
    # the 3-D points carry the matching grid's resolution: fit planes on the left grid
    # subsampled by the binning factor; window and stride are metric, at canopy distance
    z_canopy = traits.get("canopy_distance", (float(np.nanmedian(depth)), "m"))[0]
    f_grid = 0.5 * (left_cam.K[0, 0] + left_cam.K[1, 1]) / b
    px_per_m = f_grid / z_canopy if np.isfinite(z_canopy) and z_canopy > 0 else f_grid
    window = max(3, int(round(params.leaf_angle_window_m * px_per_m)) | 1)
    stride = max(1, int(round(params.leaf_angle_stride_m * px_per_m)))
    angles = leaf_angles(
        points[::b, ::b],
        leaf[::b, ::b],
        window,
        params.leaf_angle_min_fraction,
        stride,
        params.leaf_angle_bin_deg,
        max_residual_m=params.leaf_angle_max_residual_m,
        max_step_m=params.leaf_angle_max_step_m,
        fit=params.leaf_angle_fit,
    )
    if np.isfinite(angles.mean_deg):
        traits["leaf_angle_mean"] = (angles.mean_deg, "deg")
        if not angles.agreement >= params.leaf_angle_min_agreement:  # NaN: cannot tell
            qc.append(f"leaf_angle_noise_dominated:{angles.agreement:.2f}")
    else:
        qc.append("leaf_angle_unavailable")
    if "height_median" not in traits:
        qc.append("too_few_plant_heights")
    if ears is None:
        qc.append("no_ear_mask")
    elif "ear_top_height" not in traits:
        qc.append("ear_top_height_unavailable")
    return StereoResult(
        depth=depth,
        height=height,
        disparity=disp,
        traits=traits,
        leaf_angles=angles,
        ground_distance_m=ground,
        ground_method=method,
        plant_mask_source=mask_source,
        plant_mask=plant,
        binning=b,
        qc=qc,
    )
