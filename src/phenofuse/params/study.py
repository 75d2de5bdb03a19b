"""``[study]``: what a MIAPPE / BrAPI export needs and the images cannot tell.

Every field is optional: a campaign without ``[study]`` still exports, and
:meth:`StudyParams.missing_fields` lists each mandatory MIAPPE v1.1 field that only this
section can give and that is missing (``phenofuse validate`` prints them as one info line,
``phenofuse export`` as one warning).
The site (latitude, longitude, elevation) comes from ``[site]``; the biological material
(variety per plot) and the experimental factors from ``plots.csv``.
"""

from __future__ import annotations

import datetime as dt
from typing import Literal

from phenofuse.params.base import Section, field


class PersonParams(Section):
    """``[[study.people]]``: one person of the study."""

    name: str = field(description="Full name")
    email: str = field("", description="E-mail address")
    role: str = field(
        "data submitter",
        description="Role in the study (e.g. principal investigator, data submitter, "
        "scientific contact)",
    )
    institution: str = field("", description="Affiliation")
    orcid: str = field("", description="ORCID or another person identifier")


class FactorParams(Section):
    """``[study.factors.<plots.csv column>]``: one experimental factor."""

    name: str = field("", description="Factor type, e.g. 'nitrogen fertilisation at tillering'")
    description: str = field("", description="What the factor's levels mean")
    unit: str = field("", description="Unit of the factor's levels, e.g. kg N/ha")


class EventParams(Section):
    """``[[study.events]]``: a dated event of the study (fertilisation, fungicide...)."""

    type: str = field(description="Event type, e.g. fertilisation, fungicide, harvest")
    date: dt.date = field(description="Date of the event (YYYY-MM-DD)")
    description: str = field("", description="What was done (product, rate, stage)")
    plots: list[str] = field(
        default_factory=list, description="Plots concerned (plot_id); empty = every plot"
    )


class StudyParams(Section):
    """``[study]``: investigation and study description for MIAPPE / BrAPI exports."""

    investigation_id: str = field(
        "", description="Unique id of the investigation (default: the campaign name)"
    )
    investigation_title: str = field("", description="Title of the investigation (project)")
    investigation_description: str = field("", description="What the investigation is about")
    license: str = field("", description="Licence of the data, e.g. CC-BY-4.0")
    title: str = field("", description="Study title (default: the campaign name and the trial)")
    description: str = field("", description="Study description (default: [campaign] description)")
    start_date: dt.date | None = field(
        None, description="Start of the study (default: the first sowing or capture date)"
    )
    end_date: dt.date | None = field(
        None, description="End of the study (default: the last capture date)"
    )
    institution: str = field("", description="Contact institution")
    country: str = field("", description="Country of the site (name or ISO 3166 code)")
    site_name: str = field("", description="Experimental site name")
    design_description: str = field(
        "", description="Description of the experimental design (blocks, randomisation)"
    )
    design_type: str = field(
        "", description="Type of experimental design, e.g. 'randomized complete block design'"
    )
    observation_unit_level_hierarchy: str = field(
        "block>plot", description="Observation unit levels, outermost first"
    )
    observation_unit_description: str = field(
        "", description="What a plot is: size, rows, sown area"
    )
    growth_facility: Literal["field", "greenhouse", "growth chamber", "other"] = field(
        "field", description="Type of growth facility"
    )
    growth_facility_description: str = field(
        "", description="Description of the growth facility (soil, previous crop, irrigation)"
    )
    cultural_practices: str = field("", description="Cultural practices (general management)")
    organism: str = field("Triticum aestivum", description="Species of the biological material")
    organism_taxon: str = field("NCBITaxon:4565", description="NCBI taxonomy id of the species")
    people: list[PersonParams] = field(
        default_factory=list, description="People of the study and their roles"
    )
    factors: dict[str, FactorParams] = field(
        default_factory=dict,
        description="Experimental factors by plots.csv column (default: the plots.csv "
        "columns that are not plot_id, trial, block, treatment, variety, sowing_date)",
    )
    events: list[EventParams] = field(
        default_factory=list, description="Dated events (sowing comes from plots.csv)"
    )

    def missing_fields(self) -> list[tuple[str, str]]:
        """The mandatory MIAPPE v1.1 fields only ``[study]`` gives that are empty, in
        checklist order: ``(field, key that supplies it)``."""
        out = [
            (f, f"[study] {attr}") for f, attr in _FROM_CONFIG if not getattr(self, attr).strip()
        ]
        if not self.people:
            out.append(("Person name", "[[study.people]] name"))
        return out


#: Mandatory MIAPPE v1.1 fields that only ``[study]`` can give: (field, attribute).
_FROM_CONFIG = (
    ("Contact institution", "institution"),
    ("Geographic location (country)", "country"),
    ("Experimental site name", "site_name"),
    ("Description of the experimental design", "design_description"),
    ("Observation unit description", "observation_unit_description"),
    ("Description of growth facility", "growth_facility_description"),
)
