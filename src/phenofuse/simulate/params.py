"""Parameters of the digital twin (scene, crop model, light, sensors, campaign).

Every number is a typed field with a unit and a one-line description; the presets of
:mod:`phenofuse.simulate.presets` only change some of them.  Defaults follow the thesis rig
and trials (docs/methods/README.md#the-thesis-rig) where the thesis gives a value.
"""

from __future__ import annotations

from pydantic import Field, field_validator

from phenofuse.params.base import Section, field


class SceneParams(Section):
    """Procedural 3-D canopy and soil."""

    row_spacing_m: float = field(0.146, description="Distance between sowing rows", unit="m", gt=0)
    camera_height_m: float = field(
        1.6, description="Height of the master camera above the soil surface", unit="m", gt=0
    )
    margin_m: float = field(
        0.25,
        description="Scene margin around the union of the camera footprints (cast shadows)",
        unit="m",
        ge=0,
    )
    heading_deg: float = field(
        0.0,
        description="Azimuth (clockwise from north) of the image's up direction; rows run "
        "along the image y axis",
        unit="deg",
    )
    tiller_lean_deg: list[float] = Field(
        default_factory=lambda: [3.0, 8.0],
        description="Range (uniform draw) of the lean of a tiller from the vertical (the main "
        "stem leans 3 deg): the shoots of a dense stand stand nearly upright, so that a "
        "plant's leaves stay together (clumping; the former 6-18 deg spread them into an "
        "almost random canopy)",
        json_schema_extra={"unit": "deg"},
    )
    leaf_segments: int = field(8, description="Segments along a leaf ribbon", ge=2)
    leaf_inclination_mean_deg: float = field(
        10.0,
        description="Mean insertion angle of leaves from the vertical once the stems have "
        "elongated (BBCH >= 37; lower leaves 8 deg flatter per rank)",
        unit="deg",
    )
    leaf_inclination_young_deg: float = field(
        28.0,
        description="Mean insertion angle of leaves from the vertical before stem elongation "
        "(BBCH <= 30); it moves linearly to leaf_inclination_mean_deg by BBCH 37",
        unit="deg",
    )
    leaf_inclination_sd_deg: float = field(
        12.0, description="Standard deviation of the insertion angle", unit="deg", ge=0
    )
    leaf_bend_deg: float = field(
        30.0,
        description="Extra inclination accumulated from base to tip (leaf curvature) for a "
        "full-length leaf",
        unit="deg",
    )
    leaf_twist_deg: float = field(
        60.0, description="Largest twist of a leaf about its midrib from base to tip", unit="deg"
    )
    leaf_length_width_ratio: float = field(13.0, description="Leaf length / maximum width", gt=1)
    leaf_texture_contrast: float = field(
        0.08,
        description="Standard deviation of the multiplicative leaf-tissue texture (mottling "
        "along the veins), fixed to the leaf surface so that every camera sees the same "
        "pattern; 0 renders uniform leaves (stereo then has nothing to match inside a leaf)",
        ge=0,
        le=0.3,
    )
    leaf_texture_cell_m: float = field(
        0.0025,
        description="Cell size across the leaf of the finer texture octave (the coarser one is "
        "2.5x larger; cells are 3x longer along the leaf, like vein-parallel streaks)",
        unit="m",
        gt=0,
    )
    spikelets_per_ear: int = field(18, description="Spikelets along the rachis of an ear", ge=4)
    ear_length_m: float = field(0.085, description="Length of a mature ear", unit="m", gt=0)
    awns: bool = field(False, description="Draw awns on the spikelets (awned varieties)")
    awn_length_m: float = field(0.05, description="Length of an awn", unit="m", gt=0)
    soil_roughness_m: float = field(
        0.006, description="Standard deviation of the soil microrelief", unit="m", ge=0
    )
    clods_per_m2: float = field(60.0, description="Number of soil clods per square metre", ge=0)
    soil_grid_m: float = field(0.015, description="Soil mesh resolution", unit="m", gt=0)
    wind_amplitude_m: float = field(
        0.004,
        description="Horizontal displacement of a canopy-top organ per m/s of wind speed",
        unit="m s m-1",
        ge=0,
    )
    wind_frequency_hz: float = field(1.2, description="Frequency of leaf sway", unit="Hz", gt=0)


class LightParams(Section):
    """Sun, sky and incident-light spectrometer."""

    cloudiness: float = field(
        0.0,
        description="Cloud cover 0 (clear sky) .. 1 (overcast): scales direct light down and "
        "moves part of it into the diffuse sky",
        ge=0,
        le=1,
    )
    aerosol_turbidity_500nm: float = field(
        0.12, description="Aerosol optical depth at 500 nm (SPECTRL2)", gt=0
    )
    precipitable_water_cm: float = field(
        1.8, description="Precipitable water (SPECTRL2)", unit="cm", gt=0
    )
    ozone_atm_cm: float = field(0.31, description="Ozone column (SPECTRL2)", unit="atm-cm", gt=0)
    ils_miscalibration_sd: float = field(
        0.03,
        description="Standard deviation of the per-date multiplicative ILS calibration error "
        "(recorded spectrum = true spectrum x factor)",
        ge=0,
    )
    canopy_scattering: float = field(
        0.5,
        description="Share of the occluded sky replaced by light scattered by the canopy "
        "(single-parameter multiple-scattering approximation)",
        ge=0,
        le=1,
    )
    sky_rays: int = field(12, description="Rays per point of the sky-visibility volume", ge=4)
    sky_grid_m: float = field(
        0.05, description="Spacing of the sky-visibility volume", unit="m", gt=0
    )


class SensorParams(Section):
    """Sensor model applied to the rendered radiance."""

    resolution_scale: float = field(
        1.0, description="Scale of width, height, fx, fy, cx, cy of every camera", gt=0, le=1
    )
    rgb_resolution_scale: float | None = field(
        None,
        description="Resolution scale of the two RGB cameras alone (the ear detector needs "
        "<= 1 mm per pixel: 0.5 or more); None = resolution_scale",
        gt=0,
        le=1,
    )
    response_model: str = field(
        "linear", description="Camera response written to rig.toml: 'linear' or 'polynomial'"
    )
    polynomial_c2_ratio: float = field(
        -0.15,
        description="Polynomial option: c2 = ratio * c1 / Hlens_sat (a compressive response)",
    )
    target_dn_fraction: float = field(
        0.75,
        description="Auto-exposure: the 99.5th percentile of the image reaches this share of "
        "full scale",
        gt=0,
        le=1,
    )
    full_well_e: float = field(10000.0, description="Electrons at full scale (shot noise)", gt=0)
    read_noise_dn: float = field(1.0, description="Read noise standard deviation", unit="DN", ge=0)
    noise: bool = field(True, description="Add shot and read noise")
    vignetting: float = field(
        0.0,
        description="Vignetting strength: gain = 1 - v * (r / r_corner)^2 (0 = none)",
        ge=0,
        le=1,
    )
    distortion: bool = field(False, description="Apply the lens distortion of rig.toml")
    distortion_k1: float = field(
        -0.08, description="k1 written to rig.toml when distortion is enabled"
    )
    time_skew_s: dict[str, float] = Field(
        default_factory=lambda: {"rgb": 0.0, "ms": 0.0, "thermal": 0.15},
        description="Trigger delay of each sensor group (rgb pair, multispectral array, "
        "thermal) after the master trigger (s)",
    )
    thermal_netd_k: float = field(0.05, description="Thermal noise (NETD)", unit="K", ge=0)
    thermal_emissivity: float = field(
        0.98, description="Emissivity the thermal camera assumes", gt=0, le=1
    )


class RigParams(Section):
    """``[rig]``: which simulated rig takes the images (:data:`phenofuse.simulate.rig.RIGS`)."""

    name: str = field(
        "thesis",
        description="Rig: 'thesis' (RGB pair, six bands 490-900 nm, thermal, spectrometer), "
        "'micasense' (5-band RedEdge-like array, master 840 nm), 'rgb_pair', 'rgb', "
        "'no_ils' (thesis rig without spectrometer), 'thermal_rgb' (one RGB + thermal)",
    )

    @field_validator("name")
    @classmethod
    def _known(cls, value: str) -> str:
        from phenofuse.simulate.rig import RIGS

        if value not in RIGS:
            raise ValueError(f"unknown rig {value!r}: choose {', '.join(RIGS)}")
        return value


class TrialParams(Section):
    """One trial of a multi-trial campaign (``CampaignParams.trials``): its own plots,
    sowing and imaging stages."""

    trial: str = field(..., description="Trial id (the plots.csv trial column)")
    variety: str = field("Mentor", description="Variety name")
    sowing_date: str = field("2020-10-20", description="Sowing date (ISO)")
    plant_density: float = field(
        275.0, description="Plants per m² (the sowing density, as the other presets)", gt=0
    )
    treatments: list[list[float]] = Field(
        default_factory=lambda: [[0, 0, 0], [60, 60, 60]],
        description="N inputs (kgN/ha) at tillering, stem elongation, flag leaf per treatment",
    )
    fungicide: list[str] = Field(
        default_factory=lambda: ["32-39-65", "32-39-65"],
        description="Fungicide BBCH stages per treatment ('' = unprotected)",
    )
    blocks: int = field(1, description="Replicates of every treatment", ge=1)
    stages_bbch: list[float] | None = Field(
        default=None,
        description="BBCH stage of each imaging date of this trial (None: the campaign's "
        "stages_bbch)",
    )


class CampaignParams(Section):
    """Which plots, dates and captures a campaign holds."""

    name: str = field("sim-small", description="Campaign name")
    trial: str = field("21-F", description="Trial id of every plot")
    variety: str = field("Mentor", description="Variety name")
    sowing_date: str = field("2020-10-20", description="Sowing date (ISO)")
    latitude: float = field(50.551, description="Site latitude (Gembloux)", unit="deg")
    longitude: float = field(4.746, description="Site longitude", unit="deg")
    elevation_m: float = field(160.0, description="Site elevation", unit="m")
    timezone: str = field("Europe/Brussels", description="IANA time zone")
    treatments: list[list[float]] = Field(
        default_factory=lambda: [[0, 0, 0], [60, 60, 60]],
        description="N inputs (kgN/ha) at tillering, stem elongation, flag leaf per treatment",
    )
    fungicide: list[str] = Field(
        default_factory=lambda: ["32-39-65", "32-39-65"],
        description="Fungicide BBCH stages per treatment ('' = unprotected)",
    )
    blocks: int = field(1, description="Replicates of every treatment", ge=1)
    stages_bbch: list[float] = Field(
        default_factory=lambda: [32.0, 65.0], description="BBCH stage of each imaging date"
    )
    captures_per_plot: int = field(2, description="Canopy captures per plot and date", ge=1)
    start_hour: float = field(
        11.0, description="Local solar-ish hour of the first capture", unit="h"
    )
    capture_interval_s: float = field(15.0, description="Time between captures", unit="s", gt=0)
    panel_captures: bool = field(True, description="Panel captures at start and end of each date")
    cloudiness_per_date: list[float] = Field(
        default_factory=lambda: [0.0, 0.3],
        description="Cloudiness of each date (cycled when shorter than the dates)",
    )
    write_correspondence: bool = field(
        True, description="Write master -> slave correspondence maps in truth/"
    )
    trials: list[TrialParams] = Field(
        default_factory=list,
        description="Several trials in one campaign folder (each its own plots, sowing, "
        "treatments and stages; plot ids run across trials); empty: one trial made of the "
        "trial, variety, sowing_date, treatments, fungicide and blocks fields above",
    )
    treatments_per_trial: int | None = field(
        None,
        description="Keep N treatments of every trial, evenly spaced through its list (the "
        "first and the last for N = 2; a smaller campaign); None keeps them all",
        ge=1,
    )
    stages_per_trial: int | None = field(
        None,
        description="Keep N imaging stages of every trial, evenly spaced (first and last "
        "included for N >= 2); None keeps them all",
        ge=1,
    )
    harvest_references: bool = field(
        False,
        description="references.csv as sampled: N content and NNI computed from the noisy %N "
        "and dry matter of the same sample, yield once per plot at harvest (BBCH 89); False "
        "draws every variable's noise independently and repeats the final yield at every "
        "date",
    )


class CalibrationParams(Section):
    """``--preset calibration``: the inputs of the calibration commands."""

    chessboard_inner: list[int] = Field(
        default_factory=lambda: [9, 6],
        description="Inner corners (columns, rows) of the 10 x 7-square chessboard",
    )
    chessboard_square_mm: dict[str, float] = Field(
        default_factory=lambda: {"ms": 24.0, "rgb": 26.0},
        description="Square side of the multispectral and stereo boards (thesis)",
    )
    chessboard_views: int = field(
        18,
        description="Chessboard images per board (views cycle through the image centre, "
        "corners and edges at each distance)",
        ge=1,
    )
    chessboard_distances_m: dict[str, list[float]] = Field(
        default_factory=lambda: {"ms": [0.5, 0.7, 0.95], "rgb": [0.55, 0.8, 1.1]},
        description="Board-centre distances (m) of the multispectral and stereo views "
        "(near: the board fills most of the image; far: it fits in a corner)",
    )
    chessboard_tilt_deg: list[float] = Field(
        default_factory=lambda: [20.0, 40.0],
        description="Range of the board tilt about the x and about the y axis (deg)",
    )
    chessboard_margin: float = field(
        0.03,
        description="Free border around the printed board in every image (fraction of the "
        "image size)",
        ge=0,
        lt=0.5,
    )
    chessboard_supersample: dict[str, int] = Field(
        default_factory=lambda: {"ms": 2, "rgb": 2},
        description="Rays per pixel side of the multispectral and stereo chessboard views: "
        "each pixel averages k x k rays (area sampling, as a sensor integrates) before the "
        "sensor model; 1 = one ray per pixel centre",
    )
    chessboard_cameras: list[str] | None = Field(
        default=None,
        description="Cameras rendering the chessboards (None: every RGB and multispectral "
        "camera); the board poses do not depend on it",
    )
    disk_distances_m: list[float] = Field(
        default_factory=lambda: [round(1.0 + 0.05 * i, 2) for i in range(25)],
        description="Distances of the heated-disk target (1.0-2.2 m every 0.05 m)",
    )
    disk_temperature_c: float = field(45.0, description="Heated disk temperature", unit="°C")
    plate_temperature_c: float = field(-5.0, description="Cold plate temperature", unit="°C")
    response_exposures: int = field(50, description="Panel images for the response curve", ge=3)
    disk_tilted_views: int = field(
        12, description="Tilted heated-disk views of the thermal camera (0 = none)", ge=0
    )
    disk_tilted_distances_m: list[float] = Field(
        default_factory=lambda: [0.6, 0.8, 1.0],
        description="Distances of the tilted heated-disk views (m)",
    )
    disk_tilted_deg: list[float] = Field(
        default_factory=lambda: [20.0, 40.0],
        description="Tilt range of the tilted heated-disk views about x and y (deg)",
    )
    disk_tilted_supersample: int = field(
        4, description="Rays per pixel side of the tilted heated-disk views", ge=1
    )
    grey_card_views: int = field(
        3, description="Grey-card views of the RGB cameras (0-3, 0 = none)", ge=0, le=3
    )


class SimulationParams(Section):
    """Everything the simulator needs; ``simulate_campaign(**overrides)`` edits it."""

    seed: int = field(0, description="Seed of every random draw")
    rig: RigParams = Field(default_factory=RigParams)
    scene: SceneParams = Field(default_factory=SceneParams)
    light: LightParams = Field(default_factory=LightParams)
    sensor: SensorParams = Field(default_factory=SensorParams)
    campaign: CampaignParams = Field(default_factory=CampaignParams)
    calibration: CalibrationParams = Field(default_factory=CalibrationParams)
