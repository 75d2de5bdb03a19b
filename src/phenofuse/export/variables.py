"""Observation variables: every value phenofuse writes as trait + method + scale (unit).

A MIAPPE / BrAPI *observation variable* is the triple trait, method and scale. phenofuse's
image traits are named ``<trait>@<organ>`` (the names of the analysis' model features, e.g.
``ndvi@sunny_leaves``), the reference measurements ``<variable>_measured`` (``lai_measured``),
the PLSR predictions ``<target>_predicted``, the season-curve summaries
``<trait>@<organ>:<summary>`` and the capture's thermal time ``thermal_time`` / ``pvtu``.

Each variable carries, where one exists, the Crop Ontology wheat trait (CO_321) it measures:
the mapping table ``crop_ontology.csv`` beside this module (docs/export.md#ontology lists it,
with the traits that have no term and why). ``relation`` there is ``variable`` (same trait,
method and scale as a CO_321 variable: its id is given), ``trait`` (same trait, another method
or scale: only the trait id) or ``none``.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from functools import cache
from importlib import resources

#: Crop Ontology wheat trait dictionary the mapping refers to.
ONTOLOGY = {
    "id": "CO_321",
    "name": "Crop Ontology wheat trait dictionary (CO_321)",
    "version": "v2023-08-16 (Planteome/CO_321-wheat-traits)",
    "url": "https://cropontology.org/term/CO_321:ROOT",
    "doi": "10.5281/zenodo.8253720",
}

#: The method's reference: the thesis phenofuse implements, and the method pages.
METHOD_REFERENCE = (
    "Dandrifosse S., Dynamics of wheat organs by close-range multimodal machine vision (PhD "
    "thesis, Gembloux Agro-Bio Tech); phenofuse docs/methods"
)

#: What each organ of the trait table covers (docs/methods/traits.md#organs).
ORGANS = {
    "image": "all pixels of the common zone of the cameras (soil included)",
    "plant": "the plant pixels (organ labels leaf and ear)",
    "leaves": "the leaf pixels",
    "sunny_leaves": "the sunlit leaf pixels",
    "shady_leaves": "the shaded leaf pixels",
    "ears": "the ear pixels / the detected ears",
}


@dataclass(frozen=True)
class TraitInfo:
    """What a phenofuse trait is and how it is measured (the variable's trait and method)."""

    name: str
    description: str
    method: str
    method_class: str = "Measurement"


#: The trait vocabulary (docs/data-format.md#the-trait-table); ``<nm>`` stands for a band.
TRAITS: dict[str, TraitInfo] = {
    "plant_ratio": TraitInfo(
        "plant ratio",
        "share of the image's pixels that are plant (ground cover), 0-1",
        "plant mask of the 800-nm master: first minimum of the NIR histogram (thesis Eq. 15)",
    ),
    "green_ratio": TraitInfo(
        "green ratio",
        "share of the image's pixels that are green plant, 0-1",
        "RGB excess-red threshold (ExR < 0.05) on the reflectance-normalised RGB image",
    ),
    "leaf_ratio": TraitInfo(
        "leaf ratio",
        "share of the image's pixels that are leaf, 0-1",
        "organ labels: plant mask minus the ear mask",
    ),  # fmt: skip
    "ear_ratio": TraitInfo(
        "ear ratio",
        "share of the image's pixels that are ear, 0-1",
        "organ labels: ear masks of the detected ears in the master frame",
    ),  # fmt: skip
    "damage_ratio": TraitInfo(
        "damage ratio",
        "share of the image's pixels that are damaged leaf (disease, senescence), 0-1",
        "NDVI below a threshold on sunny and shady leaves (thesis Ch. VIII 3.2)",
    ),
    "height_median": TraitInfo(
        "canopy height, median",
        "median height above ground of the plant pixels",
        "stereo SGBM depth map of the RGB pair, ground plane from the soil, median over plant",
    ),  # fmt: skip
    "height_p75": TraitInfo(
        "canopy height, 75th percentile",
        "75th percentile of the plant pixels' height",
        "stereo SGBM depth map of the RGB pair, 75th percentile over plant pixels",
    ),  # fmt: skip
    "height_p95": TraitInfo(
        "plant height (canopy height, 95th percentile)",
        "95th percentile of the plant pixels' height above ground: the thesis' plant height",
        "stereo SGBM depth map of the RGB pair, 95th percentile over plant pixels",
    ),
    "height_mean": TraitInfo(
        "canopy height, mean",
        "mean height above ground of the plant pixels",
        "stereo SGBM depth map of the RGB pair, mean over plant pixels",
    ),  # fmt: skip
    "ear_top_height": TraitInfo(
        "ear top height",
        "mean over the detected ears of their 95th-percentile height",
        "ear masks on the stereo height map",
    ),  # fmt: skip
    "leaf_angle_mean": TraitInfo(
        "mean leaf angle",
        "mean inclination of the leaf surface from horizontal",
        "normals of the stereo surface over leaf pixels",
    ),  # fmt: skip
    "plausible_height_pct": TraitInfo(
        "plausible height share",
        "share of plant pixels with a plausible stereo height",
        "stereo SGBM: valid disparity within the plausible height range",
    ),  # fmt: skip
    "canopy_distance": TraitInfo(
        "camera-canopy distance",
        "distance from the left RGB camera to the canopy",
        "stereo SGBM depth of the plant pixels",
    ),  # fmt: skip
    "ear_count": TraitInfo(
        "ear count",
        "ears detected in the frame",
        "ONNX YOLO detector, tiles merged",
        "Counting",
    ),  # fmt: skip
    "ear_density": TraitInfo(
        "ear density",
        "ears per square metre of ground",
        "ear count divided by the frame's ground footprint at the ear layer (thesis Eq. 9)",
        "Computation",
    ),  # fmt: skip
    "brf_<nm>": TraitInfo(
        "bidirectional reflectance factor at <nm> nm",
        "reflectance factor of the band centred at <nm> nm",
        "inverse camera response, ILS irradiance, per-date panel correction (thesis Eq. 12-14)",
    ),
    "panel_brf_<nm>": TraitInfo(
        "panel reflectance at <nm> nm",
        "BRF of the reference panel (panel captures)",
        "panel region of a panel capture, ILS irradiance",
    ),  # fmt: skip
    "ndvi": TraitInfo(
        "NDVI",
        "normalized difference vegetation index (nir - red) / (nir + red)",
        "per-pixel index on the BRF bands playing nir and red (thesis Eq. 17)",
        "Computation",
    ),  # fmt: skip
    "ndre": TraitInfo(
        "NDRE",
        "normalized difference red edge index (nir - red_edge) / (nir + red_edge)",
        "per-pixel index on the BRF bands playing nir and red_edge (thesis Eq. 18)",
        "Computation",
    ),  # fmt: skip
    "cirededge": TraitInfo(
        "CIrededge",
        "red-edge chlorophyll index nir / red_edge - 1",
        "per-pixel index on the BRF bands playing nir and red_edge (thesis Eq. 19)",
        "Computation",
    ),  # fmt: skip
    "temperature": TraitInfo(
        "temperature",
        "surface temperature",
        "thermal camera registered on the master frame",
    ),  # fmt: skip
    "cwsi": TraitInfo(
        "crop water stress index",
        "(T - T_wet) / (T_dry - T_wet) of the sunny leaves, 0-1",
        "Jones (1999) reference temperatures from the weather at the capture",
        "Computation",
    ),  # fmt: skip
    "sun_zenith": TraitInfo(
        "sun zenith angle", "apparent sun zenith at the capture", "pvlib SPA", "Computation"
    ),
    "cloudiness_index": TraitInfo(
        "cloudiness index",
        "incident-light spectrum relative to clear sky (thesis Eq. 16)",
        "ILS spectrum integrated over 350-1000 nm",
        "Computation",
    ),  # fmt: skip
    "plant_mask_error": TraitInfo(
        "plant-mask error of a slave",
        "disagreement of a registered slave's plant mask",
        "registration quality check",
        "Computation",
    ),  # fmt: skip
}

#: Traits computed per organ as the median of a per-pixel value over the organ's mask.
PER_ORGAN_MEDIANS = ("brf_<nm>", "ndvi", "ndre", "cirededge", "temperature")

#: Capture-level analysis variables (``analysis_capture_times``).
ANALYSIS_TRAITS: dict[str, TraitInfo] = {
    "thermal_time": TraitInfo(
        "thermal time from sowing",
        "degree-days since sowing (base 0, optimum 35, max 45 °C)",
        "daily mean air temperature of weather.csv, STICS-style response",
        "Computation",
    ),  # fmt: skip
    "pvtu": TraitInfo(
        "photo-vernalo-thermal units from sowing",
        "thermal time weighted by the photoperiod and vernalisation factors",
        "STICS-style formulation on weather.csv and the site's day length",
        "Computation",
    ),
}

#: Season-curve summaries of ``analysis_dynamics`` (``<trait>@<organ>:<summary>``).
DYNAMICS_SUMMARIES = {
    "max_value": ("season maximum", "maximum of the fitted curve", "trait's unit"),
    "max_time": ("time of the season maximum", "time axis value of the maximum", "time"),
}


@dataclass(frozen=True)
class OntologyTerm:
    """The CO_321 term a phenofuse variable measures (a row of ``crop_ontology.csv``)."""

    relation: str
    trait_id: str = ""
    trait_name: str = ""
    variable_id: str = ""
    variable_name: str = ""
    note: str = ""


@dataclass(frozen=True)
class ObservationVariable:
    """One exported variable: trait + method + scale, with a stable id.

    Attributes
    ----------
    id : str
        Stable id and name (``ndvi@plant``, ``lai_measured``...).
    trait : str
        phenofuse trait (or reference variable) name.
    organ : str
        Organ of an image trait; ``""`` for the other kinds.
    kind : str
        ``image`` (the trait table), ``measured`` (references.csv), ``predicted`` (PLSR),
        ``dynamics`` (season-curve summaries) or ``analysis`` (thermal time).
    trait_name, description : str
        The variable's trait, in words.
    method, method_class : str
        How it is obtained; class as in the Crop Ontology (Measurement, Computation,
        Counting, Estimation).
    unit : str
        The scale (unit; ``1`` for dimensionless).
    level : str
        Observation level of its values: ``capture``, ``plot_date`` or ``plot``.
    ontology : OntologyTerm
        The CO_321 term, if any.
    methods : tuple of str
        The method strings of the records (parameters included), as the store has them.
    """

    id: str
    trait: str
    organ: str
    kind: str
    trait_name: str
    description: str
    method: str
    method_class: str
    unit: str
    level: str
    ontology: OntologyTerm
    methods: tuple[str, ...] = field(default=())

    @property
    def scale_class(self) -> str:
        """BrAPI / CO scale data type of the values."""
        return "Numerical"


def _pattern(trait: str) -> str:
    """``brf_800`` -> ``brf_<nm>``; other names unchanged."""
    return re.sub(r"^(panel_)?brf_[0-9.]+$", lambda m: f"{m.group(1) or ''}brf_<nm>", trait)


@cache
def ontology_table() -> dict[tuple[str, str], OntologyTerm]:
    """``crop_ontology.csv``: ``(trait or pattern, organ or '*' or '')`` -> term."""
    text = resources.files("phenofuse.export").joinpath("crop_ontology.csv").read_text("utf-8")
    out = {}
    for row in csv.DictReader(text.splitlines()):
        out[(row["trait"], row["organ"])] = OntologyTerm(
            relation=row["relation"],
            trait_id=row["co_trait_id"],
            trait_name=row["co_trait_name"],
            variable_id=row["co_variable_id"],
            variable_name=row["co_variable_name"],
            note=row["note"],
        )
    return out


def ontology_term(trait: str, organ: str) -> OntologyTerm:
    """The CO_321 term of a trait (image traits by organ; ``organ=''`` for the others)."""
    table = ontology_table()
    key = _pattern(trait)
    for k in ((key, organ), (key, "*")):
        if k in table:
            return table[k]
    return OntologyTerm("none", note="not in the mapping table: no ontology term looked up")


def trait_info(trait: str) -> TraitInfo:
    """The description of a trait of the trait table (bands filled in for ``brf_<nm>``)."""
    key = _pattern(trait)
    info = TRAITS.get(key) or ANALYSIS_TRAITS.get(key)
    if info is None:
        return TraitInfo(trait, f"phenofuse trait {trait}", "phenofuse pipeline")
    nm = trait.rsplit("_", 1)[-1] if key != trait else ""
    return TraitInfo(
        info.name.replace("<nm>", nm),
        info.description.replace("<nm>", nm),
        info.method,
        info.method_class,
    )


def image_variable(
    trait: str, organ: str, unit: str, methods: tuple[str, ...] = ()
) -> ObservationVariable:
    """The variable of an image trait of the trait table (one ``(trait, organ)`` pair)."""
    info = trait_info(trait)
    where = ORGANS.get(organ, organ)
    method = info.method
    if _pattern(trait) in PER_ORGAN_MEDIANS:
        method += "; median over all pixels" if organ == "image" else f"; median over {where}"
    return ObservationVariable(
        id=f"{trait}@{organ}",
        trait=trait,
        organ=organ,
        kind="image",
        trait_name=f"{info.name} of {where}" if organ != "image" else info.name,
        description=info.description,
        method=method,
        method_class=info.method_class,
        unit=unit or "1",
        level="capture",
        ontology=ontology_term(trait, organ),
        methods=tuple(sorted(set(methods))),
    )


def reference_variable(name: str, unit: str, description: str) -> ObservationVariable:
    """The variable of a destructive reference measurement (references.csv)."""
    return ObservationVariable(
        id=f"{name}_measured",
        trait=name,
        organ="",
        kind="measured",
        trait_name=description,
        description=description,
        method="field sampling and laboratory measurement (references.csv)",
        method_class="Measurement",
        unit=unit or "1",
        level="plot_date",
        ontology=ontology_term(name, ""),
    )


def predicted_variable(
    target: str, unit: str, model: dict, level: str = "plot_date"
) -> ObservationVariable:
    """The variable of a PLSR prediction (one saved model of ``phenofuse analyse``): per plot
    and date, or per plot for a model on season features (yield)."""
    n = model.get("n_components", "?")
    feats = model.get("features", [])
    return ObservationVariable(
        id=f"{target}_predicted",
        trait=target,
        organ="",
        kind="predicted",
        trait_name=f"{target} predicted from image traits",
        description=f"{target} estimated by PLSR from the plot's image traits"
        + (" of the date" if level == "plot_date" else " over the season"),
        method=f"PLSR, {n} components, on {len(feats)} image traits (results/models/{target}.json)",
        method_class="Computation",
        unit=unit or "1",
        level=level,
        ontology=ontology_term(target, ""),
    )


def analysis_variable(name: str, unit: str) -> ObservationVariable:
    """The variable of a capture-level analysis value (thermal time, PVTU)."""
    info = ANALYSIS_TRAITS[name]
    return ObservationVariable(
        id=name,
        trait=name,
        organ="",
        kind="analysis",
        trait_name=info.name,
        description=info.description,
        method=info.method,
        method_class=info.method_class,
        unit=unit,
        level="capture",
        ontology=ontology_term(name, ""),
    )


def dynamics_variable(
    trait: str, organ: str, summary: str, unit: str, smoothing: str
) -> ObservationVariable:
    """The variable of a season-curve summary (integral over a period, maximum, its time)."""
    info = trait_info(trait)
    if summary.startswith("integral_"):
        period = summary.removeprefix("integral_")
        what = f"integral over the {period.replace('_', ' ')} period"
    else:
        what = DYNAMICS_SUMMARIES[summary][1]
    return ObservationVariable(
        id=f"{trait}@{organ}:{summary}",
        trait=trait,
        organ=organ,
        kind="dynamics",
        trait_name=f"{info.name} of {ORGANS.get(organ, organ)}: {what}",
        description=f"{what} of the plot's season curve of {trait}@{organ}",
        method=f"cubic smoothing spline against thermal time ({smoothing})",
        method_class="Computation",
        unit=unit,
        level="plot",
        ontology=OntologyTerm("none", note="season-curve summary: no ontology term"),
    )
