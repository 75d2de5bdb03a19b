"""Parameters of the stereo stage (``[stereo]`` table, docs/methods/stereo.md).

Defaults come from the thesis (Ch. IV): rectification (Bouguet), 2 x 2 averaging to
1280 x 1024, OpenCV SGBM with a 9-px block for 8-bit input (15 px for 12-bit), uniqueness 5,
disparity range widened automatically when the disparity histogram piles up at its maximum,
gap filling by WLS or by Yun's neighbourhood interpolation, plausible top 0.6 m below the
cameras.
"""

from __future__ import annotations

from typing import Literal

from phenofuse.params.base import Section, field


class StereoParams(Section):
    """Stereo matching, gap filling, depth, height and 3-D descriptors of the RGB pair."""

    # Input conversion ------------------------------------------------------------------
    bit_depth: int | None = field(
        None,
        description="Bits per sample of the input images; None = from the dtype "
        "(uint8 -> 8, uint16 -> 16, float -> 16)",
        unit="bit",
        ge=1,
        le=32,
    )
    contrast_low_pct: float = field(
        0.5,
        description="Percentile of the pair's joint histogram mapped to 0 when > 8-bit "
        "input is converted to 8 bits (linear stretch, same mapping for both images)",
        unit="%",
        ge=0,
        lt=50,
    )
    contrast_high_pct: float = field(
        99.5,
        description="Percentile of the pair's joint histogram mapped to 255 when > 8-bit "
        "input is converted to 8 bits",
        unit="%",
        gt=50,
        le=100,
    )
    tone: Literal["sqrt", "linear"] = field(
        "sqrt",
        description="Tone curve applied to > 8-bit input before the 8-bit stretch: sqrt "
        "(equalises shot noise, keeps texture in shadows) or linear",
    )
    binning: int = field(
        2,
        description="Average the rectified grey images over binning x binning squares before "
        "matching (thesis: 2 -> 1280 x 1024); 1 = full resolution; lowered automatically so "
        "that the matching grid keeps min_matching_width_px",
        ge=1,
        le=8,
    )
    min_matching_width_px: int = field(
        1280,
        description="Binning is lowered (down to 1) while the binned width would fall below "
        "this: a 640-px image is matched unbinned, a 2560-px one at 1280 px; 0 = always bin",
        unit="px",
        ge=0,
    )
    rectify_alpha: float = field(
        1.0,
        description="cv2.stereoRectify free scaling: 1 = every source pixel kept (black "
        "borders are masked out), 0 = only valid pixels (crops the field of view when the "
        "pixels are not square, fx != fy)",
        ge=-1,
        le=1,
    )

    # SGBM -------------------------------------------------------------------------------
    block_size_8bit: int = field(
        5,
        description="SGBM matching block for 8-bit input (thesis: 9 px on real leaves; 5 px "
        "follows the 5-15 mm wide leaves of the 1-mm matching grid, see docs/stereo.md)",
        unit="px",
        ge=1,
    )
    block_size_high_bit: int = field(
        5,
        description="SGBM matching block for input deeper than 8 bits (thesis: 15 px after "
        "a bit-shift conversion; the square-root stretch keeps the contrast that the large "
        "block made up for)",
        unit="px",
        ge=1,
    )
    block_size: int | None = field(
        None,
        description="Force the SGBM block size whatever the bit depth; None = from bit depth",
        unit="px",
        ge=1,
    )
    p1: int | None = field(
        None,
        description="SGBM penalty for disparity changes of 1 px; None = 8 * block_size^2",
        ge=0,
    )
    p2: int | None = field(
        None,
        description="SGBM penalty for larger disparity changes; None = 32 * block_size^2",
        ge=0,
    )
    pre_filter_cap: int = field(
        63,
        description="SGBM pre-filter cap: the x-derivative used by the matching cost is "
        "clipped to +-cap (63 = OpenCV's largest, keeps the contrast of leaf edges)",
        ge=1,
        le=63,
    )
    uniqueness_ratio: int = field(
        5, description="SGBM uniqueness margin (thesis: 5)", unit="%", ge=0, le=100
    )
    min_disparity: int = field(
        0, description="Smallest disparity searched, in matching-grid px (after binning)", unit="px"
    )
    num_disparities: int = field(
        96,
        description="Width of the disparity search range in matching-grid px (multiple of 16); "
        "96 covers 1.0-1.6 m on the thesis pair after binning, widening handles the rest",
        unit="px",
        ge=16,
        multiple_of=16,
    )
    auto_widen: bool = field(
        True,
        description="Widen the disparity range and match again when the disparity histogram "
        "piles up at its upper limit (thesis Ch. IV §3.2)",
    )
    widen_fraction: float = field(
        0.005,
        description="Share of valid disparities within 2 px of the upper limit that triggers "
        "widening",
        ge=0,
        le=1,
    )
    widen_step: int = field(
        32, description="Disparities added at each widening", unit="px", ge=16, multiple_of=16
    )
    max_num_disparities: int = field(
        256, description="Largest disparity range reached by widening", unit="px", ge=16
    )
    lr_max_diff: int = field(
        1,
        description="Left-right consistency: largest difference between the left and the "
        "back-matched right disparity (SGBM disp12MaxDiff); -1 = no check",
        unit="px",
        ge=-1,
    )
    speckle_window_size: int = field(
        100,
        description="Largest connected disparity blob treated as a speckle and removed; 0 = off",
        unit="px",
        ge=0,
    )
    speckle_range: int = field(
        2, description="Disparity variation inside one connected blob", unit="px", ge=0
    )
    mode: Literal["sgbm", "hh", "sgbm_3way", "hh4"] = field(
        "sgbm_3way",
        description="OpenCV SGBM mode: sgbm (5 directions), hh (8, full DP), sgbm_3way "
        "(fastest), hh4",
    )

    subpixel_refine: bool = field(
        True,
        description="Refine SGBM's sub-pixel disparities by local Gauss-Newton steps (removes "
        "the pull towards integer disparities)",
    )
    refine_window: int = field(9, description="Window of the sub-pixel refinement", unit="px", ge=3)
    refine_iterations: int = field(2, description="Sub-pixel refinement passes", ge=1)

    # Gap filling -------------------------------------------------------------------------
    fill: Literal["wls", "yun", "none"] = field(
        "yun",
        description="Gap filling: wls (cv2.ximgproc, Min et al. 2014; fills everything, may "
        "extrapolate), yun (interpolate only where enough neighbours are valid) or none",
    )
    wls_lambda: float = field(8000.0, description="WLS filter smoothness (lambda)", ge=0)
    wls_sigma_color: float = field(
        1.5, description="WLS filter sensitivity to image edges (sigma colour)", gt=0
    )
    yun_window: int = field(
        7, description="Side of the neighbourhood examined around a gap pixel", unit="px", ge=3
    )
    yun_min_valid: float = field(
        0.4,
        description="Share of valid pixels the neighbourhood needs before a gap pixel is filled",
        gt=0,
        le=1,
    )
    yun_iterations: int = field(
        10, description="Filling passes (each pass can use pixels filled by the previous)", ge=1
    )
    yun_statistic: Literal["mean", "background"] = field(
        "background",
        description="Value given to a gap pixel: mean of its valid neighbours, or background "
        "(their smallest disparity, the farthest surface: left-right-check gaps are mostly "
        "occlusions behind a nearer leaf)",
    )

    # Depth and height --------------------------------------------------------------------
    camera_ground_distance_m: float | None = field(
        None,
        description="Distance from the left camera to the ground along its optical axis; "
        "None = estimated from visible soil pixels",
        unit="m",
        gt=0,
    )
    min_soil_fraction: float = field(
        0.001,
        description="Share of the image that must be soil with a matched depth, in the "
        "deepest soil mode, before the ground distance is taken from soil (else from the "
        "deepest valid pixels)",
        ge=0,
        le=1,
    )
    ground_mode_bin_m: float = field(
        0.004,
        description="Bin width of the histogram of soil depths whose deepest mode is the "
        "ground (soil seen through small gaps takes the depth of the leaves in front, so the "
        "median of all soil depths is too near)",
        unit="m",
        gt=0,
    )
    ground_mode_min_share: float = field(
        0.05,
        description="Smallest height of the deepest soil-depth mode, relative to the "
        "highest mode, for it to count as the ground",
        gt=0,
        le=1,
    )
    ground_fallback_distance_m: float | None = field(
        None,
        description="Camera-ground distance used when too little soil is visible (closed "
        "canopies from heading on), e.g. the platform's nominal mounting height; flagged "
        "ground_distance:nominal. None = the ground_fallback_percentile of all depths (in a "
        "closed canopy the deepest stereo depths are mismatches: heights off by 0.1-0.5 m "
        "on the simulator at BBCH 65)",
        unit="m",
        gt=0,
    )
    ground_fallback_percentile: float = field(
        99.0,
        description="Percentile of all valid depths used as ground distance when too little soil "
        "is visible",
        unit="%",
        gt=50,
        le=100,
    )
    exr_threshold: float = field(
        0.05,
        description="Excess Red threshold of the RGB plant mask used when no plant mask is "
        "given (thesis, on relative reflectance); see exr_adaptive",
        ge=-1,
        le=1,
    )
    exr_adaptive: bool = field(
        True,
        description="Threshold ExR at Otsu's value when its histogram is bimodal: on raw "
        "digital numbers the unequal channel irradiances shift ExR (soil falls below 0.05); "
        "the fixed exr_threshold is used when the histogram is not bimodal",
    )
    exr_max_valley_ratio: float = field(
        0.7,
        description="The adaptive ExR threshold is used when the smoothed histogram at Otsu's "
        "value is at most this share of the lower of its two modes (a clear valley)",
        ge=0,
        le=1,
    )
    yellow_blue_max: float = field(
        0.15,
        description="Senescent tissue in the RGB plant mask: pixels that are not green "
        "(Excess Red) and whose blue share B / (R + G + B) is below this count as plant for "
        "the heights, the ground estimate and the leaf angles (ripening canopies are yellow; "
        "soil has more blue); 0 = green tissue only. Same meaning as [plant] "
        "rgb_yellow_blue_max",
        ge=0,
        le=1,
    )
    yellow_min_share: float = field(
        0.05,
        description="Yellow pixels join the plant mask once they cover this share of the "
        "image (a senescent canopy); below it they are mostly sunlit soil and the mask is "
        "green tissue alone. Same meaning as [plant] rgb_senescent_min",
        ge=0,
        le=1,
    )
    plausible_min_distance_m: float = field(
        0.6,
        description="Plausible top of the canopy, as a distance below the cameras (thesis: "
        "0.6 m); heights between the ground and it are plausible",
        unit="m",
        ge=0,
    )

    # 3-D descriptors ---------------------------------------------------------------------
    leaf_angle_window_m: float = field(
        0.007,
        description="Side of the window whose 3-D leaf points are fitted by a plane, at the "
        "canopy distance (converted to px of the matching grid, at least 3 px)",
        unit="m",
        gt=0,
    )
    leaf_angle_min_fraction: float = field(
        0.5,
        description="Share of the window that must be points of the centre's leaf surface",
        gt=0,
        le=1,
    )
    leaf_angle_max_step_m: float | None = field(
        0.004,
        description="Depth step between neighbouring points that separates two surfaces "
        "(a leaf over another); windows fit only the centre's surface; None = no cut",
        unit="m",
        gt=0,
    )
    leaf_angle_max_residual_m: float | None = field(
        None,
        description="Plane fits whose points deviate more than this from the plane (RMS) are "
        "discarded; None keeps all",
        unit="m",
        gt=0,
    )
    leaf_angle_fit: Literal["ray_ols", "tls"] = field(
        "ray_ols",
        description="Plane fit of a window: least squares along the viewing ray (stereo "
        "errors lie along the rays; unbiased gradient) or total least squares (isotropic "
        "errors; tilts noisy fits towards vertical)",
    )
    leaf_angle_min_agreement: float = field(
        0.4,
        description="Neighbour agreement of the fitted inclinations (share of their spread "
        "that side-by-side windows of one leaf share) below which the leaf angles are "
        "flagged as noise-dominated in qc (exact simulated geometry 0.72-0.74, simulated "
        "stereo depth 0.13-0.20)",
        ge=0,
        le=1,
    )
    leaf_angle_stride_m: float = field(
        0.004,
        description="Distance between the centres of the plane fits at the canopy distance",
        unit="m",
        gt=0,
    )
    leaf_angle_bin_deg: float = field(
        10.0, description="Bin width of the leaf zenith-angle distribution", unit="deg", gt=0, le=90
    )
    min_ear_pixels: int = field(
        20,
        description="Smallest ear object (with heights) used for the ear-top height",
        unit="px",
        ge=1,
    )
    min_plant_pixels: int = field(
        100,
        description="Fewest plant pixels with a height needed to report height descriptors",
        unit="px",
        ge=1,
    )

    def sgbm_block_size(self, bit_depth: int) -> int:
        """Block size for an input of ``bit_depth`` bits (odd, px)."""
        if self.block_size is not None:
            size = self.block_size
        else:
            size = self.block_size_8bit if bit_depth <= 8 else self.block_size_high_bit
        return size if size % 2 == 1 else size + 1
