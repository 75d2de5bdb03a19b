"""``--format miappe-isa``: MIAPPE v1.1 as ISA-Tab for plant phenotyping.

The layout follows the MIAPPE ISA-Tab for plant phenotyping (MIAPPE/ISA-Tab-for-plant-
phenotyping and the MIAPPE v1.1 checklist's ISA mapping), docs/export.md#miappe-isa-tab:

``i_investigation.txt``   investigation, contacts, and one STUDY block per trial: MIAPPE's
                          study fields as ``Comment[...]``, design descriptors, factors, the
                          Growth / Phenotyping / Data Transformation protocols
``s_<study>.txt``         biological material (one source per variety: organism, genus,
                          species, infraspecific name) -> Growth -> observation units (one
                          sample per plot: type, spatial distribution, factor values)
``a_<study>.txt``         the plot-level phenotyping assay: one row per canopy capture
                          (date, capture id, master image as raw data file)
``d_<study>.txt``         the capture-level data file: observation unit, timestamp, one
                          column per variable (Variable ID of the trait definition file)
``d_<study>_plot_date.txt`` per plot and date (references, predictions); ``d_<study>_plot.txt``
                          per plot (season summaries), when there are such values
``tdf.txt``               the trait definition file: variable, trait, method, scale and their
                          Crop Ontology accessions
``provenance.json``       software version, configuration hash, run id
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from phenofuse.export.bundle import Bundle
from phenofuse.export.study import MIAPPE_VERSION, Study
from phenofuse.export.variables import METHOD_REFERENCE, ONTOLOGY

NCBI = ("NCBITAXON", "http://purl.obolibrary.org/obo/ncbitaxon.owl", "NCBI organismal "
        "classification")  # fmt: skip


def _cell(value) -> str:
    """One ISA-Tab cell: no tab, no line break."""
    text = "" if value is None else str(value)
    if text in ("nan", "None", "NaT"):
        return ""
    return " ".join(text.replace("\t", " ").split())


def _line(label: str, *values) -> str:
    return "\t".join([label, *(_cell(v) for v in values)])


def _split_name(name: str) -> tuple[str, str]:
    """``'Jane Q. Doe'`` -> (``'Doe'``, ``'Jane Q.'``); a single word is the last name."""
    parts = name.split()
    return (parts[-1], " ".join(parts[:-1])) if parts else ("", "")


def _contacts(prefix: str, bundle: Bundle) -> list[str]:
    s = bundle.study
    people = s.people
    names = [_split_name(p.name) for p in people]
    return [
        _line(f"{prefix} Person Last Name", *(n[0] for n in names)),
        _line(f"{prefix} Person First Name", *(n[1] for n in names)),
        _line(f"{prefix} Person Mid Initials", *("" for _ in people)),
        _line(f"{prefix} Person Email", *(p.email for p in people)),
        _line(f"{prefix} Person Phone", *("" for _ in people)),
        _line(f"{prefix} Person Fax", *("" for _ in people)),
        _line(f"{prefix} Person Address", *("" for _ in people)),
        _line(f"{prefix} Person Affiliation", *(p.institution or s.institution for p in people)),
        _line(f"{prefix} Person Roles", *(p.role for p in people)),
        _line(f"{prefix} Person Roles Term Accession Number", *("" for _ in people)),
        _line(f"{prefix} Person Roles Term Source REF", *("" for _ in people)),
        _line("Comment[Person ID]", *(p.orcid for p in people)),
    ]


def _publications(prefix: str) -> list[str]:
    return [
        _line(f"{prefix} PubMed ID"),
        _line(f"{prefix} Publication DOI"),
        _line(f"{prefix} Publication Author List"),
        _line(f"{prefix} Publication Title"),
        _line(f"{prefix} Publication Status"),
        _line(f"{prefix} Publication Status Term Accession Number"),
        _line(f"{prefix} Publication Status Term Source REF"),
    ]


def _events_text(bundle: Bundle, st: Study) -> str:
    events = [e for e in bundle.study.events if not e.plots or set(e.plots) & set(st.plots)]
    return "; ".join(
        f"{e.type} {e.date}" + (f" ({e.description})" if e.description else "") for e in events
    )


def _files(st: Study, bundle: Bundle) -> dict[str, str]:
    names = {"study": f"s_{st.id}.txt", "assay": f"a_{st.id}.txt", "data": f"d_{st.id}.txt"}
    for level in ("plot_date", "plot"):
        if level in bundle.tables and _study_rows(bundle.tables[level], st).shape[0]:
            names[level] = f"d_{st.id}_{level}.txt"
    return names


def _study_block(bundle: Bundle, st: Study) -> list[str]:
    s = bundle.study
    f = _files(st, bundle)
    data_files = [f["data"], *(f[k] for k in ("plot_date", "plot") if k in f)]
    practices = "; ".join(x for x in (s.cultural_practices, _events_text(bundle, st)) if x)
    lines = [
        "STUDY",
        _line("Study Identifier", st.id),
        _line("Study Title", st.title),
        _line("Study Description", st.description or st.title),
        _line("Comment[Study Start Date]", st.start_date),
        _line("Comment[Study End Date]", st.end_date),
        _line("Comment[Study Contact Institution]", s.institution),
        _line("Comment[Study Country]", s.country),
        _line("Comment[Study Experimental Site]", s.site_name),
        _line("Comment[Study Latitude]", s.latitude),
        _line("Comment[Study Longitude]", s.longitude),
        _line("Comment[Study Altitude]", f"{s.elevation_m:g} m"),
        _line("Study Submission Date", bundle.provenance["exported_at"][:10]),
        _line("Study Public Release Date"),
        _line("Study File Name", f["study"]),
        _line("Comment[Description of Growth Facility]", s.growth_facility_description),
        _line("Comment[Type of Growth Facility]", s.growth_facility),
        _line("Comment[Trait Definition File]", "tdf.txt"),
        _line("Comment[Study Data File Link]", ";".join(data_files)),
        _line(
            "Comment[Study Data File Description]",
            "tab-separated; d_<study>.txt: one row per capture (observation unit, timestamp), "
            "one column per Variable ID of tdf.txt; _plot_date: per plot and date; _plot: per "
            "plot",
        ),
        _line("Comment[Study Data File Version]", bundle.provenance["software_version"]),
        "STUDY DESIGN DESCRIPTORS",
        _line("Study Design Type", s.design_type or "not specified"),
        _line("Study Design Type Term Accession Number"),
        _line("Study Design Type Term Source REF"),
        _line("Comment[Study Design Description]", s.design_description),
        _line("Comment[Observation Unit Level Hierarchy]", s.observation_unit_level_hierarchy),
        _line("Comment[Observation Unit Description]", s.observation_unit_description),
        _line("Comment[Map of Experimental Design]"),
        "STUDY PUBLICATIONS",
        *_publications("Study"),
        "STUDY FACTORS",
        _line("Study Factor Name", *(x.name for x in s.factors)),
        _line("Study Factor Type", *(x.name for x in s.factors)),
        _line("Study Factor Type Term Accession Number", *("" for _ in s.factors)),
        _line("Study Factor Type Term Source REF", *("" for _ in s.factors)),
        _line("Comment[Study Factor Description]",
              *(" ".join(p for p in (x.description, f"({x.unit})" if x.unit else "") if p)
                for x in s.factors)),
        _line("Comment[Study Factor Values]", *(";".join(x.values) for x in s.factors)),
        "STUDY ASSAYS",
        _line("Study Assay File Name", f["assay"]),
        _line("Study Assay Measurement Type", "phenotyping"),
        _line("Study Assay Measurement Type Term Accession Number"),
        _line("Study Assay Measurement Type Term Source REF"),
        _line("Study Assay Technology Type", "plot level analysis"),
        _line("Study Assay Technology Type Term Accession Number"),
        _line("Study Assay Technology Type Term Source REF"),
        _line("Study Assay Technology Platform", "close-range multi-sensor imaging (phenofuse)"),
        "STUDY PROTOCOLS",
        _line("Study Protocol Name", "Growth", "Phenotyping", "Data Transformation"),
        _line("Study Protocol Type", "Growth", "Phenotyping", "Data Transformation"),
        _line("Study Protocol Type Term Accession Number", "", "", ""),
        _line("Study Protocol Type Term Source REF", "", "", ""),
        _line(
            "Study Protocol Description",
            practices or "not specified",
            "close-range RGB stereo, multispectral and thermal captures of each plot",
            f"phenofuse {bundle.provenance['software_version']}: registration, reflectance, "
            "organ masks and per-organ traits per capture; plot means per date; analysis",
        ),
        _line("Study Protocol URI", "", "", ""),
        _line("Study Protocol Version", "", "", bundle.provenance["software_version"]),
        _line("Study Protocol Parameters Name", "", "", ""),
        _line("Study Protocol Parameters Name Term Accession Number", "", "", ""),
        _line("Study Protocol Parameters Name Term Source REF", "", "", ""),
        _line("Study Protocol Components Name", "", "", ""),
        _line("Study Protocol Components Type", "", "", ""),
        _line("Study Protocol Components Type Term Accession Number", "", "", ""),
        _line("Study Protocol Components Type Term Source REF", "", "", ""),
        "STUDY CONTACTS",
        *_contacts("Study", bundle),
    ]  # fmt: skip
    return lines


def investigation_text(bundle: Bundle) -> str:
    """``i_investigation.txt``."""
    s = bundle.study
    lines = [
        "ONTOLOGY SOURCE REFERENCE",
        _line("Term Source Name", NCBI[0], ONTOLOGY["id"]),
        _line("Term Source File", NCBI[1], ONTOLOGY["url"]),
        _line("Term Source Version", "", ONTOLOGY["version"]),
        _line("Term Source Description", NCBI[2], ONTOLOGY["name"]),
        "INVESTIGATION",
        _line("Investigation Identifier", s.investigation_id),
        _line("Investigation Title", s.investigation_title),
        _line("Investigation Description", s.investigation_description),
        _line("Investigation Submission Date", bundle.provenance["exported_at"][:10]),
        _line("Investigation Public Release Date"),
        _line("Comment[License]", s.license),
        _line("Comment[MIAPPE version]", MIAPPE_VERSION),
        _line("Comment[Created with]", f"phenofuse {bundle.provenance['software_version']}"),
        _line("Comment[phenofuse config hash]", bundle.provenance["config_hash"]),
        _line("Comment[phenofuse run id]", bundle.provenance["run_id"]),
        "INVESTIGATION PUBLICATIONS",
        *_publications("Investigation"),
        "INVESTIGATION CONTACTS",
        *_contacts("Investigation", bundle),
    ]
    for st in s.studies:
        lines += _study_block(bundle, st)
    return "\n".join(lines) + "\n"


def _study_rows(table: pd.DataFrame, st: Study) -> pd.DataFrame:
    return table[table["plot_id"].astype(str).isin(st.plots)]


def study_table(bundle: Bundle, st: Study) -> pd.DataFrame:
    """``s_<study>.txt``: material -> Growth -> plots."""
    s = bundle.study
    materials = {m.id: m for m in s.materials}
    plots = bundle.plots.set_index("plot_id")
    rows = []
    levels = s.observation_unit_level_hierarchy.split(">")
    for pid in st.plots:
        m = materials[s.plot_material[pid]]
        plot = plots.loc[pid]
        where = ";".join(
            f"{lv}:{pid if lv == levels[-1] else plot.get(lv, '')}"
            for lv in levels
            if lv == levels[-1] or str(plot.get(lv, ""))
        )
        row = {
            "Source Name": m.id,
            "Characteristics[Organism]": m.taxon.replace("NCBITaxon", "NCBITAXON"),
            "Characteristics[Genus]": m.genus,
            "Characteristics[Species]": m.species,
            "Characteristics[Infraspecific Name]": m.infraspecific_name,
            "Protocol REF": "Growth",
            "Sample Name": pid,
            "Characteristics[Observation Unit Type]": levels[-1],
            "Characteristics[Spatial Distribution]": where,
        }
        for f in s.factors:
            row[f"Factor Value[{f.name}]"] = plot.get(f.column, "")
        rows.append(row)
    return pd.DataFrame(rows)


def _master_file(captures: pd.DataFrame) -> pd.Series:
    """Per capture, the first image file of the manifest (the raw data of the assay row)."""
    files = [c for c in captures.columns if c.startswith("file_")]
    master = [c for c in files if c.startswith("file_ms800")] + files
    out = pd.Series("", index=captures.index)
    for col in reversed(master):
        v = captures[col].fillna("").astype(str).replace("nan", "")
        out = out.where(v == "", v)
    return out


def assay_table(bundle: Bundle, st: Study) -> pd.DataFrame:
    """``a_<study>.txt``: one row per canopy capture of the study's plots."""
    c = bundle.captures
    c = c[(c["kind"] == "canopy") & c["plot_id"].astype(str).isin(st.plots)].copy()
    c = c.sort_values(["time", "capture_id"])
    raw = _master_file(c)
    when = pd.to_datetime(c["time"], utc=True).dt.tz_convert(bundle.timezone)
    data = f"d_{st.id}.txt"
    return pd.DataFrame(
        {
            "Sample Name": c["plot_id"].astype(str).to_numpy(),
            "Protocol REF": "Phenotyping",
            "Date": when.map(lambda t: t.isoformat()).to_numpy(),
            "Assay Name": c["capture_id"].astype(str).to_numpy(),
            "Raw Data File": raw.replace("", "NA").to_numpy(),
            "Protocol REF.1": "Data Transformation",
            "Derived Data File": data,
        }
    )


def data_tables(bundle: Bundle, st: Study) -> dict[str, pd.DataFrame]:
    """The study's data files: capture level, and plot-date / plot levels when present."""
    names = _files(st, bundle)
    cap = _study_rows(bundle.tables["capture"], st)
    cap = cap[cap["kind"] == "canopy"]
    variables = {v.id for v in bundle.variables}
    keep = [c for c in cap.columns if c in variables]
    out = {
        names["data"]: pd.concat(
            [
                pd.DataFrame({
                    "Assay Name": cap["capture_id"].to_numpy(),
                    "Observation Unit ID": cap["plot_id"].to_numpy(),
                    "Observation Timestamp": cap["time"].to_numpy(),
                }),
                cap[keep].reset_index(drop=True),
            ],
            axis=1,
        )
    }  # fmt: skip
    for level in ("plot_date", "plot"):
        if level not in names:
            continue
        t = _study_rows(bundle.tables[level], st)
        keep = [c for c in t.columns if c in variables]
        ids = {"Observation Unit ID": t["plot_id"].to_numpy()}
        if level == "plot_date":
            ids["Date"] = t["date"].to_numpy()
        out[names[level]] = pd.concat([pd.DataFrame(ids), t[keep].reset_index(drop=True)], axis=1)
    return out


def trait_definitions(bundle: Bundle) -> pd.DataFrame:
    """``tdf.txt``: one row per variable, with the Crop Ontology accessions."""
    rows = []
    for v in bundle.variables:
        o = v.ontology
        rows.append(
            {
                "Variable ID": v.id,
                "Variable Name": v.trait_name,
                "Variable Accession Number": o.variable_id,
                "Trait": o.trait_name or v.trait_name,
                "Trait Accession Number": o.trait_id,
                "Method": v.method,
                "Method Accession Number": "",
                "Method Description": f"{v.description}; {v.method}"
                + (f" [{' | '.join(v.methods)}]" if v.methods else ""),
                "Reference Associated to the Method": METHOD_REFERENCE,
                "Scale": v.unit,
                "Scale Accession Number": "",
                "Time Scale": {"capture": "date-time", "plot_date": "date"}.get(v.level, ""),
            }
        )
    return pd.DataFrame(rows)


def _write_table(df: pd.DataFrame, path: Path) -> None:
    header = [c.split(".")[0] if c.startswith("Protocol REF") else c for c in df.columns]
    body = df.map(_cell)
    body.columns = header
    body.to_csv(path, sep="\t", index=False, lineterminator="\n")


def write_isatab(bundle: Bundle, folder: Path) -> list[Path]:
    """Write the ISA-Tab files of the bundle into ``folder``."""
    written = []
    path = folder / "i_investigation.txt"
    path.write_text(investigation_text(bundle), encoding="utf-8")
    written.append(path)
    for st in bundle.study.studies:
        names = _files(st, bundle)
        tables = {names["study"]: study_table(bundle, st), names["assay"]: assay_table(bundle, st)}
        tables.update(data_tables(bundle, st))
        for name, df in tables.items():
            _write_table(df, folder / name)
            written.append(folder / name)
    _write_table(trait_definitions(bundle), folder / "tdf.txt")
    written.append(folder / "tdf.txt")
    path = folder / "provenance.json"
    path.write_text(json.dumps(bundle.provenance, indent=2) + "\n")
    written.append(path)
    return written
