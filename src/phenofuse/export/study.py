"""The study description of an export, from ``[study]``, ``[site]``, plots.csv and captures.

MIAPPE v1.1 (Papoutsoglou et al. 2020, *New Phytologist* 227: 260-273) names the fields a
plant phenotyping dataset must carry. phenofuse derives what it can (identifiers, dates,
location, biological material from the ``variety`` column, experimental factors from the
plots.csv factor columns, sowing events) and takes the rest from ``[study]``;
:func:`missing_miappe_fields` lists the mandatory ones still missing, each with the key that
supplies it.

One MIAPPE *study* per trial (plots.csv ``trial``; the whole campaign when there is none);
the campaign is the *investigation*; observation units are the plots.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import pandas as pd

from phenofuse.config import CampaignInfo, SiteConfig
from phenofuse.params.study import StudyParams

MIAPPE_VERSION = "1.1"

#: plots.csv columns that describe the layout, not a factor.
LAYOUT_COLUMNS = ("plot_id", "trial", "block", "treatment", "variety", "sowing_date", "row",
                  "column", "x", "y", "replicate", "rep", "genotype", "germplasm")  # fmt: skip


@dataclass(frozen=True)
class Person:
    name: str
    email: str = ""
    role: str = ""
    institution: str = ""
    orcid: str = ""


@dataclass(frozen=True)
class Factor:
    """An experimental factor: a plots.csv column and its levels."""

    column: str
    name: str
    description: str
    unit: str
    values: tuple[str, ...]


@dataclass(frozen=True)
class Event:
    type: str
    date: str
    description: str
    plots: tuple[str, ...] = ()


@dataclass(frozen=True)
class Material:
    """Biological material: the seed lot of a variety."""

    id: str
    organism: str
    taxon: str
    genus: str
    species: str
    infraspecific_name: str


@dataclass(frozen=True)
class Study:
    """One MIAPPE study: one trial of the campaign."""

    id: str
    trial: str
    title: str
    description: str
    start_date: str
    end_date: str
    plots: tuple[str, ...]


@dataclass
class StudyDescription:
    """Everything MIAPPE asks of an investigation and its studies."""

    investigation_id: str
    investigation_title: str
    investigation_description: str
    license: str
    studies: list[Study]
    institution: str
    country: str
    site_name: str
    latitude: float
    longitude: float
    elevation_m: float
    design_description: str
    design_type: str
    observation_unit_level_hierarchy: str
    observation_unit_description: str
    growth_facility: str
    growth_facility_description: str
    cultural_practices: str
    people: list[Person]
    factors: list[Factor]
    events: list[Event]
    materials: list[Material]
    plot_material: dict[str, str] = field(default_factory=dict)
    constant_factors: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class MissingField:
    """A mandatory MIAPPE field with no value: its name and the ``[study]`` key to set."""

    field: str
    key: str

    def __str__(self) -> str:
        return f"{self.field} ({self.key})"


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]+", "_", text).strip("_") or "study"


def material_id(variety: str) -> str:
    """Biological material id of a variety (``Triticum_aestivum_<variety>``)."""
    return f"Triticum_aestivum_{_slug(variety)}" if variety else "Triticum_aestivum"


def _dates(values: pd.Series) -> list[str]:
    d = pd.to_datetime(values, errors="coerce").dropna()
    return sorted(d.dt.strftime("%Y-%m-%d").unique())


def describe_study(
    s: StudyParams,
    campaign: CampaignInfo,
    site: SiteConfig,
    plots: pd.DataFrame,
    capture_dates: pd.DataFrame,
) -> StudyDescription:
    """Resolve the study description: ``[study]`` first, then what the data tell.

    Parameters
    ----------
    s, campaign, site
        ``[study]``, ``[campaign]`` (name, description) and ``[site]`` of campaign.toml.
    plots
        plots.csv (text columns).
    capture_dates
        ``plot_id, date`` (local ``YYYY-MM-DD``) of the canopy captures.
    """
    name = campaign.name
    plots = plots.fillna("").astype(str)
    trials = (
        sorted(t for t in plots["trial"].unique() if t) if "trial" in plots.columns else []
    ) or [""]
    studies = []
    for trial in trials:
        sub = plots if not trial else plots[plots["trial"] == trial]
        ids = tuple(sub["plot_id"])
        cap = capture_dates[capture_dates["plot_id"].isin(ids)]["date"]
        sown = _dates(sub["sowing_date"]) if "sowing_date" in sub.columns else []
        dates = sorted(cap.unique())
        start = str(s.start_date) if s.start_date else (sown or dates or [""])[0]
        end = str(s.end_date) if s.end_date else (dates or [""])[-1]
        sid = _slug(f"{name}_{trial}" if trial else name)
        title = s.title or (f"{name}: trial {trial}" if trial else name)
        if s.title and trial and len(trials) > 1:
            title = f"{s.title} (trial {trial})"
        studies.append(Study(sid, trial, title, s.description or campaign.description,
                             start, end, ids))  # fmt: skip
    genus, _, species = s.organism.partition(" ")
    varieties = sorted(v for v in plots.get("variety", pd.Series(dtype=str)).unique() if v)
    materials = [
        Material(material_id(v), s.organism, s.organism_taxon, genus, species, v)
        for v in varieties or [""]
    ]
    plot_material = {
        p: material_id(v)
        for p, v in zip(plots["plot_id"], plots.get("variety", [""] * len(plots)), strict=True)
    }
    factor_cols = (
        list(s.factors)
        or [c for c in plots.columns if c.lower() not in LAYOUT_COLUMNS]
        or (["treatment"] if "treatment" in plots.columns else [])
    )
    factors, constant = [], []
    for col in factor_cols:
        if col not in plots.columns:
            continue
        f = s.factors.get(col)
        levels = tuple(sorted(v for v in plots[col].unique() if v))
        if len(levels) < 2:  # MIAPPE: a factor has 2+ values; one level is a constant
            constant.append(f"{col} = {levels[0] if levels else '(empty)'}")
            continue
        factors.append(Factor(col, (f.name if f else "") or col.replace("_", " "),
                              f.description if f else "", f.unit if f else "", levels))  # fmt: skip
    events = []
    if "sowing_date" in plots.columns:
        for day, g in plots.groupby("sowing_date", sort=True):
            if day:
                events.append(Event("sowing", day, "sowing date from plots.csv",
                                    tuple(g["plot_id"])))  # fmt: skip
    for e in s.events:
        events.append(Event(e.type, str(e.date), e.description, tuple(e.plots)))
    return StudyDescription(
        investigation_id=s.investigation_id or _slug(name),
        investigation_title=s.investigation_title or name,
        investigation_description=s.investigation_description or campaign.description,
        license=s.license,
        studies=studies,
        institution=s.institution,
        country=s.country,
        site_name=s.site_name,
        latitude=site.latitude,
        longitude=site.longitude,
        elevation_m=site.elevation_m,
        design_description=s.design_description,
        design_type=s.design_type,
        observation_unit_level_hierarchy=s.observation_unit_level_hierarchy,
        observation_unit_description=s.observation_unit_description,
        growth_facility=s.growth_facility,
        growth_facility_description=s.growth_facility_description,
        cultural_practices=s.cultural_practices,
        people=[Person(p.name, p.email, p.role, p.institution, p.orcid) for p in s.people],
        factors=factors,
        events=sorted(events, key=lambda e: (e.date, e.type)),
        materials=materials,
        plot_material=plot_material,
        constant_factors=constant,
    )


def missing_miappe_fields(study: StudyParams, desc: StudyDescription) -> list[MissingField]:
    """The mandatory MIAPPE v1.1 fields with no value, in checklist order: those only
    ``[study]`` gives (:meth:`~phenofuse.params.study.StudyParams.missing_fields`), and a
    study's start date when neither ``[study]``, a sowing date nor a capture gives it."""
    out = [MissingField(f, k) for f, k in study.missing_fields()]
    for st in desc.studies:
        if not st.start_date:
            out.append(MissingField(f"Start date of study {st.id}", "[study] start_date"))
    return out
