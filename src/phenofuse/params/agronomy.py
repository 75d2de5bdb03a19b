"""Parameters of the campaign analysis (``[analysis]`` table, thesis Ch. III §3 and Ch. VIII).

Sub-tables: ``[analysis.thermal_time]`` (thermal time and Photo-Vernalo-Thermic Units from
sowing, docs/methods/thermal-time-nitrogen.md), ``[analysis.nitrogen]`` (the critical N dilution
curve of Justes et al. 1994), ``[analysis.dynamics]`` (season curves of the traits and their
integrals over named periods), ``[analysis.models]`` (PLSR from image traits to the destructive
references) and ``[analysis.stats]``.

Sources of the defaults: the thesis of S. Dandrifosse, *Dynamics of wheat organs by close-range
multimodal machine vision* ("thesis"), which takes the thermal-time parameters from Duchene et
al. (2021); the STICS crop model (Brisson et al. 2003, 2009) for the formulation and for the
parameters the thesis does not give; Justes et al. (1994) for the N dilution curve.
"""

from __future__ import annotations

import datetime as dt
from typing import Literal

from pydantic import field_validator, model_validator

from phenofuse.params.base import Section, field


class ThermalTimeParams(Section):
    """``[analysis.thermal_time]``: degree-days and PVTU from sowing (STICS formulation)."""

    base_temperature_c: float = field(
        0.0,
        description="Temperature below which development stops (STICS tdmin; thesis, after "
        "Duchene et al. 2021)",
        unit="°C",
    )
    optimum_temperature_c: float = field(
        35.0,
        description="Temperature of the fastest development: degree-days rise linearly from "
        "the base up to it (STICS tdmax; thesis)",
        unit="°C",
    )
    maximum_temperature_c: float = field(
        45.0,
        description="Temperature at which development stops again: degree-days fall linearly "
        "from the optimum to 0 at it (STICS tcxstop; thesis)",
        unit="°C",
    )
    temperature_response: Literal["daily_mean", "sub_daily"] = field(
        "daily_mean",
        description="'daily_mean': the response is applied to the daily mean air temperature "
        "(STICS daily step); 'sub_daily': the response of each weather record, averaged over "
        "the day (matters only on days crossing the base or the optimum)",
    )
    min_records_per_day: int = field(
        1,
        description="Weather records with a temperature a local day needs to count as "
        "covered (fewer: the day is missing)",
        ge=1,
    )
    apply_photoperiod: bool = field(
        True, description="Multiply the degree-days by the photoperiod factor RFPI (PVTU)"
    )
    photoperiod_base_h: float = field(
        6.0,
        description="Photoperiod at and below which RFPI = 0 (STICS phobase; thesis)",
        unit="h",
        ge=0,
        le=24,
    )
    photoperiod_saturation_h: float = field(
        20.0,
        description="Photoperiod at and above which RFPI = 1 (STICS phosat; thesis)",
        unit="h",
        ge=0,
        le=24,
    )
    photoperiod_min_factor: float = field(
        0.0,
        description="Floor of RFPI (STICS sensiphot: 0 = fully photoperiod-sensitive, "
        "1 = insensitive; 0 for the STICS wheat cultivars)",
        ge=0,
        le=1,
    )
    twilight_angle_deg: float = field(
        6.0,
        description="Sun-centre depression below the horizon that ends the photoperiod "
        "(6 = civil twilight, as STICS; 0.8333 = sunrise to sunset with refraction)",
        unit="deg",
        ge=-10,
        le=18,
    )
    apply_vernalisation: bool = field(
        True, description="Multiply the degree-days by the vernalisation factor RFVI (PVTU)"
    )
    vernalisation_optimum_c: float = field(
        6.5,
        description="Temperature of a full vernalising day (STICS tfroid of wheat; the "
        "thesis does not give it)",
        unit="°C",
    )
    vernalisation_range_c: float = field(
        10.0,
        description="Half-width of the vernalising temperatures around the optimum (STICS "
        "ampfroid; thesis)",
        unit="°C",
        gt=0,
    )
    vernalisation_days_required: float = field(
        38.0,
        description="Vernalising days after which RFVI = 1 (STICS jvc; 38 for the wheat "
        "cultivars Soissons, Thesee, Sideral of the STICS wheat file, 50 for Promentin; the "
        "thesis does not give it)",
        unit="d",
        gt=0,
    )
    vernalisation_days_minimum: float = field(
        7.0,
        description="Vernalising days below which RFVI = 0 (STICS jvcmini of wheat)",
        unit="d",
        ge=0,
    )
    sowing_date: dt.date | None = field(
        None,
        description="Sowing date of every plot (YYYY-MM-DD); None = each plot's sowing_date "
        "in plots.csv",
    )
    within_day: Literal["end_of_day", "interpolate"] = field(
        "end_of_day",
        description="Thermal time of a capture: 'end_of_day' = the sum up to the end of its "
        "local day; 'interpolate' = the previous day's sum + the elapsed fraction of the "
        "capture day x that day's units",
    )

    @model_validator(mode="after")
    def _check(self) -> ThermalTimeParams:
        if not self.base_temperature_c < self.optimum_temperature_c < self.maximum_temperature_c:
            raise ValueError(
                "temperatures must satisfy base < optimum < maximum, got "
                f"{self.base_temperature_c}, {self.optimum_temperature_c}, "
                f"{self.maximum_temperature_c}"
            )
        if self.photoperiod_base_h >= self.photoperiod_saturation_h:
            raise ValueError(
                f"photoperiod_base_h {self.photoperiod_base_h} must be below "
                f"photoperiod_saturation_h {self.photoperiod_saturation_h}"
            )
        if self.vernalisation_days_minimum >= self.vernalisation_days_required:
            raise ValueError(
                f"vernalisation_days_minimum {self.vernalisation_days_minimum} must be below "
                f"vernalisation_days_required {self.vernalisation_days_required}"
            )
        return self


class NitrogenParams(Section):
    """``[analysis.nitrogen]``: critical N dilution curve of winter wheat (Justes et al. 1994).

    ``N_c = coefficient_pct x DM^-exponent`` (%N, DM in t/ha) above ``plateau_dm_t_ha``,
    ``N_c = plateau_n_pct`` below (thesis Eq. 1).
    """

    coefficient_pct: float = field(
        5.35,
        description="a of N_c = a DM^-b: critical %N at 1 t/ha (Justes et al. 1994; thesis Eq. 1)",
        unit="%",
        gt=0,
    )
    exponent: float = field(
        0.442,
        description="b of N_c = a DM^-b (Justes et al. 1994; thesis Eq. 1)",
        ge=0,
    )
    plateau_n_pct: float = field(
        4.4,
        description="Critical %N of small crops, below plateau_dm_t_ha (Justes et al. 1994)",
        unit="%",
        gt=0,
    )
    plateau_dm_t_ha: float = field(
        1.55,
        description="Above-ground dry matter below which N_c = plateau_n_pct (Justes et al. 1994)",
        unit="t/ha",
        ge=0,
    )


class DynamicsParams(Section):
    """``[analysis.dynamics]``: season curve of each trait and its integral over periods
    (thesis Ch. VIII §4, Fig. 54; phenofuse.agronomy.dynamics)."""

    spline_degree: Literal[3] = field(
        3,
        description="Degree of the smoothing spline: cubic (thesis: scipy UnivariateSpline, "
        "k = 3), the only degree fitted",
    )
    smoothing: Literal["gcv", "noise"] | float = field(
        "gcv",
        description="Smoothing of the cubic spline: 'gcv' = penalty lambda by generalised "
        "cross-validation (searched on a unit-free scale); a number = that lambda ((°C·d)^3, "
        "0 interpolates); 'noise' = the thesis' UnivariateSpline with s = n sigma^2 (robust "
        "noise estimate); the thesis does not state its smoothing factor",
    )
    min_dates: int = field(
        5,
        description="Fewest distinct dates a plot's trait curve needs to be fitted (5 for "
        "the smoothing spline, 4 for 'noise')",
        ge=4,
    )
    time_axis: Literal["pvtu", "thermal_time"] = field(
        "pvtu",
        description="Time axis of the curves and periods: 'pvtu' (Photo-Vernalo-Thermic "
        "Units, as the thesis) or 'thermal_time' (plain degree-days)",
    )
    periods: dict[str, tuple[float, float]] = field(
        default_factory=lambda: {"ear_fertility": (412.0, 725.0), "grain_filling": (725.0, 1139.0)},
        description="Named integration periods [start, end] on the time axis (thesis: ear "
        "fertility 412-725, grain filling 725-1139 °C·d, from the 2020 phenology)",
        unit="°C·d",
    )

    @field_validator("smoothing")
    @classmethod
    def _smoothing(cls, value: str | float) -> str | float:
        if not isinstance(value, str) and not 0 <= value < float("inf"):
            raise ValueError(f"smoothing lambda {value} must be a finite number >= 0")
        return value

    @model_validator(mode="after")
    def _check(self) -> DynamicsParams:
        need = 4 if self.smoothing == "noise" else 5
        if self.min_dates < need:
            raise ValueError(
                f"min_dates {self.min_dates}: smoothing {self.smoothing!r} needs at least "
                f"{need} dates"
            )
        for name, (start, end) in self.periods.items():
            if not start < end:
                raise ValueError(f"period {name!r}: start {start} must be before end {end}")
        return self


#: The thesis' candidate predictors of the PLSR models (Table 17, Ch. VIII §2.4):
#: 2D ratios, leaf angle, heights, leaf BRF and the indices of the image, the leaves and
#: the sunny leaves (``<trait>@<organ>``).
THESIS_PREDICTORS = (
    "leaf_ratio@image",
    "plant_ratio@image",
    "green_ratio@image",
    "ear_ratio@image",
    "leaf_angle_mean@leaves",
    "height_p95@plant",
    "height_mean@plant",
    *(f"brf_{nm}@leaves" for nm in (490, 550, 680, 720, 800, 900)),
    *(
        f"{i}@{o}"
        for i in ("ndvi", "cirededge", "ndre")
        for o in ("image", "leaves", "sunny_leaves")
    ),
)


class ModelsParams(Section):
    """``[analysis.models]``: PLSR from image traits to the references (thesis Ch. VIII §2.4)."""

    targets: list[str] = field(
        default_factory=lambda: ["lai", "dry_matter", "n_content", "n_pct", "nni"],
        description="Reference variables predicted (canonical names of references.csv; thesis: "
        "LAI, dry matter, N content, %N, NNI)",
    )
    features: list[str] = field(
        default_factory=lambda: list(THESIS_PREDICTORS),
        description="Image traits used as predictors (<trait>@<organ>; default: the thesis' "
        "22 candidate predictors, Table 17: 2D ratios, leaf angle, p95 and mean height, leaf "
        "BRF, NDVI / CIrededge / NDRE of the image, leaves and sunny leaves); those the run "
        "did not make are named in the notes; empty = every image trait but exclude",
    )
    max_components: int = field(
        10, description="Largest number of PLSR latent components tried", ge=1
    )
    n_splits: int = field(
        10, description="Random train / test splits of the internal validation (thesis)", ge=1
    )
    test_fraction: float = field(
        0.3,
        description="Fraction of the samples in each random test split (thesis: 70/30)",
        gt=0,
        lt=1,
    )
    validation_trial_column: str = field(
        "trial",
        description="plots.csv column naming the trial of the external validation (thesis: "
        "train 20-F, 20-FP, 21-FP, test 21-F)",
    )
    external_test_trials: list[str] = field(
        default_factory=list,
        description="Trials held out for the external validation; empty = none",
    )
    random_seed: int = field(0, description="Seed of the random splits")
    exclude: list[str] = field(
        default_factory=lambda: [
            "panel_*",
            "sun_*",
            "cloudiness_index",
            "canopy_distance",
            "plausible_height_pct",
            "plant_mask_error",
            "ear_count",
        ],
        description="Traits never used as predictors when features is empty (shell patterns): "
        "acquisition conditions, processing quality measures and counts that depend on the "
        "image area, not the crop",
    )
    average_by: Literal["plot", "treatment"] = field(
        "treatment",
        description="Samples of the models: means per plot and date, or per trial, treatment "
        "and date (thesis: per management scenario and date)",
    )
    max_days_apart: int = field(
        3,
        description="A reference sample is matched to the plot's captures of the nearest date "
        "at most this many days away",
        unit="d",
        ge=0,
    )
    min_samples: int = field(8, description="Fewest matched samples a model is fitted on", ge=3)
    yield_predictors: list[str] = field(
        default_factory=lambda: [
            "ear_density@ears",
            "height_p95@plant:max",
            "ndvi@plant:grain_filling",
            "ndvi@plant:ear_fertility",
            "green_ratio@image:grain_filling",
            "plant_ratio@image:grain_filling",
        ],
        description="Yield predictors per plot: <trait>@<organ> (its season maximum with "
        "':max', its integral over a [analysis.dynamics] period with ':<period>', else its "
        "mean); thesis: ear density, maximum p95 height, traits integrated over the periods",
    )


class StatsParams(Section):
    """``[analysis.stats]``: statistical tests (thesis Ch. V §4.3.3)."""

    alpha: float = field(
        0.05, description="Significance level of the ANOVA and Tukey HSD (thesis)", gt=0, lt=1
    )
    traits: list[str] = field(
        default_factory=lambda: [
            "ear_density@ears",
            "height_p95@plant",
            "plant_ratio@image",
            "green_ratio@image",
            "ndvi@plant",
            "damage_ratio@image",
        ],
        description="Traits compared between treatments (<trait>@<organ>): Tukey letters per "
        "date and the two-way mixed ANOVA",
    )


class AnalysisParams(Section):
    """``[analysis]``: campaign-level analysis of the trait tables (thesis Ch. III §3, Ch. VIII)."""

    thermal_time: ThermalTimeParams = field(
        default_factory=ThermalTimeParams,
        description="Thermal time and Photo-Vernalo-Thermic Units from sowing",
    )
    nitrogen: NitrogenParams = field(
        default_factory=NitrogenParams,
        description="Critical N dilution curve (NNI, Justes et al. 1994)",
    )
    dynamics: DynamicsParams = field(
        default_factory=DynamicsParams,
        description="Season curves of the traits and their integrals over periods",
    )
    models: ModelsParams = field(
        default_factory=ModelsParams,
        description="PLSR models from image traits to the references",
    )
    stats: StatsParams = field(default_factory=StatsParams, description="Statistical tests")
