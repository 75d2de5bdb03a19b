"""Parameters of the registration stage (``[registration]``, docs/methods/registration.md)."""

from __future__ import annotations

from typing import Literal

from pydantic import model_validator

from phenofuse.params.base import Section, field

#: Every registration method known to the stage.
METHODS = (
    "ddtm",
    "sift",
    "surf",
    "orb",
    "akaze",
    "dft",
    "ecc",
    "bspline",
    "bspline_fine",
    "depth",
)
Method = Literal[
    "ddtm", "sift", "surf", "orb", "akaze", "dft", "ecc", "bspline", "bspline_fine", "depth"
]
Strategy = Literal["real-time", "fast", "accurate", "highly-accurate", "depth"]
FEATURE_METHODS = ("sift", "surf", "orb", "akaze")
BSPLINE_METHODS = ("bspline", "bspline_fine")


class FeatureParams(Section):
    """Feature-based refinement (SIFT, SURF, ORB, A-KAZE + homography)."""

    match_fraction: dict[str, float] = field(
        default_factory=lambda: {"sift": 0.5, "surf": 0.5, "orb": 0.3, "akaze": 0.5},
        description="Share of the best (lowest-distance) cross-checked matches kept for the "
        "homography, per method (thesis: tuned per method and camera)",
    )
    match_fraction_per_camera: dict[str, dict[str, float]] = field(
        default_factory=dict,
        description="Optional override {camera: {method: fraction}} of match_fraction",
    )
    max_features: int = field(5000, description="Most key points detected per image", ge=10)
    min_matches: int = field(12, description="Fewest kept matches to fit a homography", ge=4)
    min_inliers: int = field(
        15, description="Fewest RANSAC inliers for a plausible homography", ge=4
    )
    robust_method: Literal["usac_magsac", "usac_default", "ransac"] = field(
        "usac_magsac", description="Robust homography estimator (OpenCV USAC or RANSAC)"
    )
    reprojection_threshold_px: float = field(
        3.0, description="Inlier threshold of the robust homography", unit="px", gt=0
    )
    confidence: float = field(0.999, description="Robust estimator confidence", gt=0, lt=1)
    max_iterations: int = field(5000, description="Robust estimator iterations", ge=10)


class DftParams(Section):
    """Fourier phase correlation (similarity, imreg_dft; thesis 'DFT')."""

    downscale: int = field(
        2, description="Integer downsampling before phase correlation (speed)", ge=1, le=16
    )
    iterations: int = field(3, description="imreg_dft similarity iterations", ge=1)
    max_scale_change: float = field(
        0.1, description="Largest relative scale change searched around DDTM", gt=0, lt=1
    )
    max_rotation_deg: float = field(
        5.0, description="Largest rotation searched around DDTM", unit="deg", gt=0, le=180
    )


class EccParams(Section):
    """Enhanced correlation coefficient refinement (OpenCV findTransformECC)."""

    motion: Literal["translation", "euclidean", "affine", "homography"] = field(
        "homography", description="ECC motion model (thesis: homography)"
    )
    input: Literal["intensity", "signed_intensity", "gradient"] = field(
        "signed_intensity",
        description="Images ECC correlates: intensities; intensities with the slave inverted "
        "when it anti-correlates with the master at the DDTM start (plants dark in the "
        "visible, bright in the NIR); or gradient magnitudes",
    )
    pyramid_levels: int = field(
        3, description="Image pyramid levels (factor 2 each), coarse to fine", ge=1, le=6
    )
    iterations: int = field(60, description="ECC iterations per pyramid level", ge=1)
    epsilon: float = field(1e-5, description="ECC convergence threshold", gt=0)
    gauss_filter_size: int = field(
        5, description="Gaussian pre-filter of ECC (odd, px)", unit="px", ge=1
    )
    min_correlation: float = field(
        0.2,
        description="Smallest final correlation coefficient for a plausible result",
        ge=-1,
        le=1,
    )


class BsplineParams(Section):
    """Elastix cubic B-spline registration with mutual information (thesis 'B-SPLINE')."""

    grid_schedule_px: list[int] = field(
        default_factory=lambda: [128, 64, 32, 16],
        description="Control-point grid spacing per resolution, coarse to final (thesis default)",
        unit="px",
        min_length=1,
    )
    fine_grid_schedule_px: list[int] = field(
        default_factory=lambda: [128, 64, 32, 16, 8, 4, 2],
        description="Schedule of the 'fine' variant, reached step by step (2 px best, 1 px worse)",
        unit="px",
        min_length=1,
    )
    working_max_side_px: int = field(
        640,
        description="Elastix runs on the master and pre-warped slave downsampled by the "
        "smallest integer factor that brings the longer side to at most this (grid spacings "
        "divided by it, the displacement field upsampled back); 0 = full resolution",
        unit="px",
        ge=0,
    )
    metric: Literal["AdvancedMattesMutualInformation", "NormalizedMutualInformation"] = field(
        "AdvancedMattesMutualInformation",
        description="Elastix similarity metric (mutual information, multimodal)",
    )
    histogram_bins: int = field(32, description="Joint histogram bins of the metric", ge=8)
    iterations: int = field(100, description="Optimiser iterations per resolution", ge=1)
    spatial_samples: int = field(
        2048, description="Random samples per iteration (RandomCoordinate sampler)", ge=256
    )
    max_pyramid_factor: int = field(
        8, description="Largest image downsampling of the elastix pyramid", ge=1
    )
    use_masks: bool = field(
        True, description="Restrict the metric to pixels valid in both images (warped borders)"
    )
    threads: int = field(
        2,
        description="ITK threads, set globally (MultiThreaderBase); setting them on the "
        "registration object segfaults (ITKElastix #295)",
        ge=1,
    )
    seed: int = field(1, description="Random seed of the elastix sampler", ge=0)


class DepthParams(Section):
    """Depth-aware, per-pixel registration (master depth map + calibrated poses)."""

    occlusion_tolerance_m: float = field(
        0.02,
        description="A master point is occluded in a slave when it lies farther than this "
        "behind the nearest surface the slave sees along that ray",
        unit="m",
        ge=0,
    )
    occlusion_tolerance_rel: float = field(
        0.01, description="Extra occlusion tolerance as a share of the depth", ge=0
    )
    hole_fill_window_px: int = field(
        5, description="Window of the conservative depth hole filling (odd)", unit="px", ge=3
    )
    hole_fill_min_valid: float = field(
        0.3,
        description="Share of valid neighbours a hole pixel needs before it is filled",
        gt=0,
        le=1,
    )
    hole_fill_iterations: int = field(
        3, description="Passes of hole filling (bounds the size of a filled hole)", ge=0
    )
    min_valid_fraction: float = field(
        0.2,
        description="Below this share of master pixels with depth, the whole slave falls back "
        "to the global/local stand-in method",
        ge=0,
        le=1,
    )
    min_plausible_height_pct: float = field(
        80.0,
        description="The stereo depth is used only when the stereo step found at least this "
        "share of plausible plant heights; otherwise the strategy's stand-in methods run",
        unit="%",
        ge=0,
        le=100,
    )
    stand_in_min_hole_fraction: float = field(
        0.2,
        description="The strategy's stand-in chain (ECC...) is run for the master pixels left "
        "without depth only when they are at least this share of the master; fewer take the "
        "DDTM at the canopy distance (full-size stereo leaves ~14 % after hole filling; the "
        "ECC stand-ins cost 7 s per capture for 0.01 mm, benchmarks/registration.py)",
        ge=0,
        le=1,
    )
    refine: Literal["none", "ecc_translation", "ecc_affine"] = field(
        "none", description="Optional light ECC refinement of the depth warp"
    )
    refine_max_shift_px: float = field(
        3.0, description="Largest shift a light refinement may apply", unit="px", gt=0
    )


class PlausibilityParams(Section):
    """Automatic QA of transforms and slaves (docs/methods/registration.md#plausibility-qa)."""

    max_deviation_mm: float = field(
        8.0,
        description="Calibration budget: how far a refinement may read the slave away from "
        "the DDTM beyond the expected parallax, on the canopy at the DDTM distance (pose "
        "calibration, platform motion between triggers; thesis DDTM 5.2 mm mean at 900 nm, "
        "corners ~1.5x). Simulator, 5 captures x 7 slaves x 5 methods at scales 0.25/0.5/1: "
        "accurate refinements exceed the parallax by <= 3.4 mm, failed ones (>= 10 mm "
        "error) by >= 33 mm",
        unit="mm",
        ge=0,
    )
    parallax_factor: float = field(
        1.0,
        description="Share of the expected residual parallax (baseline x depth range, "
        "between the nearest and farthest scene depth, DDTM plane included) a refinement may "
        "add to the budget; 1 = the largest correction a global plane can physically make",
        ge=0,
    )
    max_off_plane_mm: float = field(
        20.0,
        description="A global transform must also match the DDTM of SOME plane between the "
        "nearest and farthest scene depth within this, on the canopy: depth moves the slave "
        "only along the parallax direction, so a deviation no plane in range explains is an "
        "error (a homography fitted to a scene spanning several depths is no single plane's, "
        "hence the margin). Simulator, 4 captures x 7 slaves x 5 methods at scale 0.25: "
        "accurate refinements (< 6 mm error) lie <= 15.8 mm off every plane; a thermal DFT "
        "with 49 mm error that the parallax rule passed lies 28 mm off",
        unit="mm",
        ge=0,
    )
    assumed_depth_range_m: float = field(
        0.3,
        description="Without a depth map the scene is assumed to lie within the DDTM distance "
        "plus or minus this (a nominal distance off the canopy by the crop height: simulated "
        "BBCH 32 plants at 1.34-1.61 m for the nominal 1.6 m)",
        unit="m",
        gt=0,
    )
    depth_range_percentiles: tuple[float, float] = field(
        (2.0, 98.0),
        description="Percentiles of the master depth map taken as the nearest and farthest "
        "scene depth (robust to stereo outliers)",
        unit="%",
    )

    max_area_change: float = field(
        0.15,
        description="Largest relative change of the warped slave footprint area against DDTM",
        gt=0,
    )
    min_jacobian: float = field(
        0.1, description="Smallest B-spline Jacobian determinant (<= 0 is a fold)", ge=0
    )
    max_jacobian: float = field(10.0, description="Largest B-spline Jacobian determinant", gt=1)
    local_factor: float = field(
        1.0,
        description="The 95th percentile of a B-spline's local displacement on top of the "
        "DDTM may reach this multiple of the deviation tolerance (max_deviation_mm + "
        "parallax). Simulator (scale 0.25, 5 captures x 6 slaves): <= 0.35 x on accurate "
        "fields, 2.5 x on the one that failed (16 mm error)",
        gt=0,
    )
    local_peak_factor: float = field(
        3.0,
        description="The largest local displacement of a B-spline may reach this multiple of "
        "the deviation tolerance (isolated spikes where the metric has no texture). "
        "Simulator: <= 1.6 x on accurate fields, 3.4 x on the failed one",
        gt=0,
    )
    black_fraction: float = field(
        0.01,
        description="A slave whose robust intensity range (p0.5-p99.5) is below this share of "
        "full scale is flagged black / flat and never warped",
        ge=0,
        le=1,
    )
    blur_ratio_min: float = field(
        0.05,
        description="A slave whose sharpness (Laplacian / image variance, in the master frame) "
        "is below this share of the master's is flagged blurred and never warped (sharp "
        "slaves: 0.3-0.9, Gaussian blur of 3 px: ~0.03)",
        ge=0,
    )

    @model_validator(mode="after")
    def _percentiles_ordered(self) -> PlausibilityParams:
        lo, hi = self.depth_range_percentiles
        if not 0 <= lo < hi <= 100:
            raise ValueError(
                f"depth_range_percentiles must be 0 <= low < high <= 100, got {lo, hi}"
            )
        return self


class StrategyConfig(Section):
    """One registration-fusion strategy (thesis Table 15)."""

    methods: list[Method] = field(
        description="Methods tried in order for optical slaves; the first plausible one wins"
    )
    thermal_methods: list[Method] = field(
        description="Methods tried in order for thermal slaves (never a B-spline)"
    )
    erosion_px: int = field(description="Erosion of the common plant mask", unit="px", ge=0)
    window_px: int = field(
        description="Side of the intensity averaging window (1 = none)", unit="px", ge=1
    )

    @model_validator(mode="after")
    def _no_thermal_bspline(self) -> StrategyConfig:
        bad = [m for m in self.thermal_methods if m in BSPLINE_METHODS]
        if bad:
            raise ValueError(f"thermal slaves never get a B-spline (got {bad})")
        return self


def _default_strategies() -> dict[str, StrategyConfig]:
    return {
        "real-time": StrategyConfig(
            methods=["ddtm"], thermal_methods=["ddtm"], erosion_px=9, window_px=7
        ),
        "fast": StrategyConfig(
            methods=["ecc", "ddtm"], thermal_methods=["ecc", "ddtm"], erosion_px=7, window_px=5
        ),
        "accurate": StrategyConfig(
            methods=["bspline", "ecc", "ddtm"],
            thermal_methods=["ecc", "ddtm"],
            erosion_px=6,
            window_px=3,
        ),
        "highly-accurate": StrategyConfig(
            methods=["bspline_fine", "bspline", "ecc", "ddtm"],
            thermal_methods=["ecc", "ddtm"],
            erosion_px=3,
            window_px=1,
        ),
        "depth": StrategyConfig(
            methods=["depth", "ecc", "ddtm"],
            thermal_methods=["depth", "ecc", "ddtm"],
            erosion_px=2,
            window_px=3,
        ),
    }


class RegistrationParams(Section):
    """``[registration]``: every camera onto the 800-nm master (docs/methods/registration.md)."""

    strategy: Strategy = field(
        "depth",
        description="Registration-fusion strategy: real-time, fast, accurate, highly-accurate "
        "(thesis Table 15) or depth (per-pixel warp from the stereo depth map)",
    )
    strategies: dict[str, StrategyConfig] = field(
        default_factory=_default_strategies,
        description="Method chains, mask erosion and averaging window of each strategy",
    )
    monomodal_slaves: list[str] = field(
        default_factory=lambda: ["ms900"],
        description="Slaves close enough to the master in content for the fine B-spline "
        "(thesis: grid refining only worked on 900 nm)",
    )
    plant_mask_error_slaves: list[str] = field(
        default_factory=lambda: ["ms900"],
        description="Slaves whose NIR plant mask is compared with the master's (plant-mask error)",
    )
    default_distance_m: float = field(
        1.45,
        description="Camera-canopy distance for the DDTM when the capture has no stereo depth "
        "(the platform's nominal distance; thesis pod ~1.6 m above the ground)",
        unit="m",
        gt=0,
    )
    features: FeatureParams = field(default_factory=FeatureParams, description="Feature methods")
    dft: DftParams = field(default_factory=DftParams, description="Phase correlation")
    ecc: EccParams = field(default_factory=EccParams, description="ECC refinement")
    bspline: BsplineParams = field(default_factory=BsplineParams, description="Elastix B-spline")
    depth: DepthParams = field(default_factory=DepthParams, description="Depth-aware warp")
    plausibility: PlausibilityParams = field(
        default_factory=PlausibilityParams, description="Automatic QA and fall-back rules"
    )

    @model_validator(mode="after")
    def _strategy_known(self) -> RegistrationParams:
        if self.strategy not in self.strategies:
            raise ValueError(
                f"strategy {self.strategy!r} has no entry in strategies "
                f"({', '.join(self.strategies)})"
            )
        return self

    def chain(self, thermal: bool) -> list[str]:
        """Method chain of the current strategy for a thermal or optical slave."""
        s = self.strategies[self.strategy]
        return list(s.thermal_methods if thermal else s.methods)
