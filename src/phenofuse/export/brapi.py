"""``--format brapi``: BrAPI v2.1 JSON documents, one file per entity.

Each file is a JSON array of complete documents (ids included), the body a BrAPI server's
``POST /<entity>`` accepts and the ``result.data`` its ``GET`` returns:

``trials.json``               the investigation (BrAPI *trial*)
``locations.json``            the site (GeoJSON point: longitude, latitude, elevation)
``germplasm.json``            one per variety (biological material)
``studies.json``              one per trial of plots.csv (MIAPPE *study*)
``observationunits.json``     the plots, with block / plot levels and the treatment factors
``observationvariables.json`` trait + method + scale, Crop Ontology ids where they exist
``observations.json``         one per value: time and capture id for the image traits
``images.json``               one per image file of a canopy capture, with its observations
``provenance.json``           software version, configuration hash, run id

The ids are phenofuse's (stable across exports of the same results): a server keeps them as
``externalReferences`` or maps them to its own.
"""

from __future__ import annotations

import json
import mimetypes
from datetime import datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import pandas as pd

from phenofuse.export.bundle import Bundle
from phenofuse.export.study import material_id
from phenofuse.export.variables import METHOD_REFERENCE, ONTOLOGY, ObservationVariable

#: Common crop name of every document.
CROP = "Wheat"
SOURCE = "phenofuse"


def _ext(kind: str, dbid: str) -> list[dict]:
    return [{"referenceId": f"{kind}:{dbid}", "referenceSource": SOURCE}]


def _datetime(day: str, tz: str) -> str | None:
    """``YYYY-MM-DD`` as midnight local time, ISO 8601 with offset (BrAPI dates are
    date-times)."""
    if not day:
        return None
    d = datetime.fromisoformat(day).replace(tzinfo=ZoneInfo(tz))
    return d.isoformat()


def _ontology_reference(term_id: str = "") -> dict:
    ref = {
        "ontologyDbId": ONTOLOGY["id"],
        "ontologyName": ONTOLOGY["name"],
        "version": ONTOLOGY["version"],
        # the data model nests the ontology itself; the wire format ignores it
        "ontology": {"ontologyDbId": ONTOLOGY["id"], "ontologyName": ONTOLOGY["name"]},
    }
    if term_id:
        ref["documentationLinks"] = [
            {"URL": f"https://cropontology.org/term/{term_id}", "type": "WEBPAGE"}
        ]
    return ref


def variable_document(v: ObservationVariable) -> dict:
    """An ObservationVariable: trait, method and scale, with the CO_321 terms."""
    o = v.ontology
    trait = {
        "traitDbId": f"trait:{v.trait}@{v.organ}" if v.organ else f"trait:{v.trait}",
        "traitName": v.trait_name,
        "traitDescription": v.description,
        "entity": v.organ or "plot",
        "attribute": v.trait,
    }
    if o.trait_id:
        trait["traitPUI"] = o.trait_id
        trait["ontologyReference"] = _ontology_reference(o.trait_id)
        trait["synonyms"] = [o.trait_name]
    doc = {
        "observationVariableDbId": v.id,
        "observationVariableName": v.id,
        "commonCropName": CROP,
        "trait": trait,
        "method": {
            "methodDbId": f"method:{v.id}",
            "methodName": v.method,
            "methodClass": v.method_class,
            "description": v.method,
            "bibliographicalReference": METHOD_REFERENCE,
        },
        "scale": {
            "scaleDbId": f"scale:{v.unit}",
            "scaleName": v.unit,
            "dataType": v.scale_class,
        },
        "contextOfUse": [v.level],
        "institution": SOURCE,
        "language": "en",
        "status": "active",
        "additionalInfo": {
            "level": v.level,
            "kind": v.kind,
            "organ": v.organ,
            "ontology_relation": o.relation,
            "ontology_note": o.note,
            "methods_used": " | ".join(v.methods),
        },
    }
    if o.variable_id:
        doc["observationVariablePUI"] = o.variable_id
        doc["ontologyReference"] = _ontology_reference(o.variable_id)
    return doc


def _number(value) -> str:
    """A value as BrAPI's string, exact (shortest repr of the float)."""
    return repr(float(value))


def build_documents(bundle: Bundle) -> dict[str, list[dict]]:
    """Every BrAPI document of an export, by file name (without ``.json``)."""
    s = bundle.study
    tz = bundle.timezone
    loc_id = f"location:{s.investigation_id}"
    trial_id = s.investigation_id
    contacts = [
        {
            "contactDbId": f"person:{i}",
            "name": p.name,
            "email": p.email or None,
            "type": p.role or None,
            "instituteName": p.institution or s.institution or None,
            "orcid": p.orcid or None,
        }
        for i, p in enumerate(s.people, 1)
    ]
    trial = {
        "trialDbId": trial_id,
        "trialName": s.investigation_title,
        "trialDescription": s.investigation_description or None,
        "commonCropName": CROP,
        "active": True,
        # a trial's dates are dates (a study's are date-times)
        "startDate": min((st.start_date for st in s.studies if st.start_date), default=None),
        "endDate": max((st.end_date for st in s.studies if st.end_date), default=None),
        "contacts": contacts,
        "externalReferences": _ext("investigation", trial_id),
        "additionalInfo": {"MIAPPE version": "1.1", "license": s.license},
    }  # fmt: skip
    location = {
        "locationDbId": loc_id,
        "locationName": s.site_name or bundle.provenance["campaign"],
        "locationType": "Field",
        "countryCode": s.country if len(s.country) == 3 else None,
        "countryName": s.country or None,
        "instituteName": s.institution or None,
        "coordinates": {
            "geoJSONDbId": f"{loc_id}:point",
            "type": "Feature",
            "geometry": {"type": "Point",
                         "coordinates": [s.longitude, s.latitude, s.elevation_m]},
        },
    }  # fmt: skip
    germplasm = [
        {
            "germplasmDbId": m.id,
            # no persistent id is known for a variety name: a local one, namespaced
            "germplasmPUI": f"{SOURCE}:{m.id}",
            "germplasmName": m.infraspecific_name or m.organism,
            "defaultDisplayName": m.infraspecific_name or m.organism,
            "accessionNumber": m.id,
            "commonCropName": CROP,
            "genus": m.genus,
            "species": m.species,
            "subtaxa": m.infraspecific_name or None,
            "additionalInfo": {"NCBI taxon": m.taxon},
        }
        for m in s.materials
    ]
    var_ids = [v.id for v in bundle.variables]
    studies = []
    for st in s.studies:
        studies.append(
            {
                "studyDbId": st.id,
                "studyName": st.title,
                "studyDescription": st.description or None,
                "studyType": "Phenotyping",
                "trialDbId": trial_id,
                "trialName": s.investigation_title,
                "locationDbId": loc_id,
                "locationName": location["locationName"],
                "commonCropName": CROP,
                "active": True,
                "startDate": _datetime(st.start_date, tz),
                "endDate": _datetime(st.end_date, tz),
                "culturalPractices": s.cultural_practices or None,
                "experimentalDesign": {
                    "experimentalDesignDbId": f"design:{st.id}",
                    "PUI": s.design_type or None,
                    "description": s.design_description or None,
                },
                "growthFacility": {
                    "PUI": s.growth_facility,
                    "description": s.growth_facility_description or None,
                },
                "observationUnitsDescription": s.observation_unit_description or None,
                "observationLevels": [
                    {"observationLevelsDbId": f"level:{name}", "levelName": name, "levelOrder": i}
                    for i, name in enumerate(s.observation_unit_level_hierarchy.split(">"))
                ],
                "observationVariableDbIds": var_ids,
                "contacts": contacts,
                "license": s.license or None,
                "dataLinks": [
                    {
                        "name": "phenofuse observations",
                        "type": "BrAPI observations",
                        "fileFormat": "application/json",
                        "url": "observations.json",
                        "version": bundle.provenance["software_version"],
                        "description": "image traits per capture, references, predictions",
                    }
                ],
                "lastUpdate": {
                    "lastUpdateDbId": f"export:{bundle.provenance['exported_at']}",
                    "timestamp": bundle.provenance["exported_at"],
                    "version": bundle.provenance["run_id"] or None,
                },
                "externalReferences": _ext("study", st.id),
                "additionalInfo": {
                    "trial": st.trial,
                    "experimental factors": [f.name for f in s.factors],
                    "events": [
                        {"type": e.type, "date": e.date, "description": e.description}
                        for e in s.events
                        if not e.plots or set(e.plots) & set(st.plots)
                    ],
                    "provenance": bundle.provenance,
                },
            }
        )
    study_of = {p: st for st in s.studies for p in st.plots}
    plots = _plot_rows(bundle)
    units = []
    for plot_id, row in plots.items():
        st = study_of.get(plot_id)
        levels = s.observation_unit_level_hierarchy.split(">")
        rel = [
            {"levelName": name, "levelCode": str(row.get(name, "")), "levelOrder": i}
            for i, name in enumerate(levels[:-1])
            if row.get(name, "")
        ]
        gid = s.plot_material.get(plot_id, material_id(""))
        units.append(
            {
                "observationUnitDbId": plot_id,
                "observationUnitName": plot_id,
                "observationUnitPUI": f"{trial_id}:{plot_id}",
                "studyDbId": st.id if st else None,
                "studyName": st.title if st else None,
                "trialDbId": trial_id,
                "trialName": s.investigation_title,
                "locationDbId": loc_id,
                "locationName": location["locationName"],
                "germplasmDbId": gid,
                "germplasmName": next((m.infraspecific_name or m.organism
                                       for m in s.materials if m.id == gid), None),
                "observationUnitPosition": {
                    "observationLevel": {
                        "levelName": levels[-1],
                        "levelCode": plot_id,
                        "levelOrder": len(levels) - 1,
                    },
                    "observationLevelRelationships": rel,
                    "entryType": "TEST",
                },
                "treatments": [
                    {"treatmentDbId": f"{f.column}={row.get(f.column, '')}", "factor": f.name,
                     "modality": str(row.get(f.column, ""))}
                    for f in s.factors
                    if str(row.get(f.column, ""))
                ],
                "externalReferences": _ext("plot", plot_id),
                "additionalInfo": {k: str(v) for k, v in row.items()},
            }
        )  # fmt: skip
    observations = _observations(bundle, study_of)
    images = _images(bundle, observations, bundle.root, tz)
    docs = {
        "trials": [trial],
        "locations": [location],
        "germplasm": germplasm,
        "studies": studies,
        "observationunits": units,
        "observationvariables": [variable_document(v) for v in bundle.variables],
        "observations": observations,
        "images": images,
    }
    return {name: [clean(d) for d in items] for name, items in docs.items()}


def clean(doc):
    """A document as both BrAPI schemas take it: no ``null`` (the wire format has no nullable
    field: an unknown value is left out) and ``additionalInfo`` values as strings (JSON text
    for lists and objects)."""
    if isinstance(doc, dict):
        out = {}
        for k, v in doc.items():
            if v is None:
                continue
            if k == "additionalInfo":
                out[k] = {ik: iv if isinstance(iv, str) else json.dumps(iv, ensure_ascii=False)
                          for ik, iv in v.items() if iv is not None}  # fmt: skip
            else:
                out[k] = clean(v)
        return out
    if isinstance(doc, list):
        return [clean(v) for v in doc]
    return doc


def _plot_rows(bundle: Bundle) -> dict[str, dict]:
    return {str(r["plot_id"]): r for r in bundle.plots.to_dict("records")}


def _observations(bundle: Bundle, study_of: dict) -> list[dict]:
    obs = bundle.observations
    obs = obs[obs["plot_id"] != ""]  # panel captures observe no plot
    s = bundle.study
    out = []
    for r in obs.itertuples(index=False):
        if r.level == "capture":
            oid = f"{r.capture_id}:{r.variable}"
            stamp = r.time
        elif r.level == "plot_date":
            oid = f"{r.plot_id}:{r.date}:{r.variable}"
            stamp = _datetime(r.date, bundle.timezone)
        else:
            oid = f"{r.plot_id}:{r.variable}"
            stamp = None
        st = study_of.get(r.plot_id)
        info = {"level": r.level}
        for k in ("capture_id", "date", "method", "qc"):
            if getattr(r, k):
                info[k] = getattr(r, k)
        out.append(
            {
                "observationDbId": oid,
                "observationUnitDbId": r.plot_id,
                "observationUnitName": r.plot_id,
                "observationVariableDbId": r.variable,
                "observationVariableName": r.variable,
                "studyDbId": st.id if st else None,
                "germplasmDbId": s.plot_material.get(r.plot_id),
                "value": _number(r.value),
                "observationTimeStamp": stamp,
                "collector": SOURCE,
                "uploadedBy": SOURCE,
                "additionalInfo": info,
            }
        )
    return out


def _images(bundle: Bundle, observations: list[dict], root: Path | None, tz: str) -> list[dict]:
    captures = bundle.captures
    if captures.empty:
        return []
    by_capture: dict[str, list[str]] = {}
    for o in observations:
        cid = o["additionalInfo"].get("capture_id")
        if cid:
            by_capture.setdefault(cid, []).append(o["observationDbId"])
    out = []
    files = [c for c in captures.columns if c.startswith("file_")]
    for r in captures.to_dict("records"):
        if r.get("kind") != "canopy" or not r.get("plot_id"):
            continue
        when = pd.Timestamp(r["time"]).tz_convert(tz).isoformat()
        for col in files:
            rel = str(r.get(col) or "")
            if not rel or rel == "nan":
                continue
            sensor = col.removeprefix("file_")
            path = (root / rel) if root is not None else Path(rel)
            doc = {
                "imageDbId": f"{r['capture_id']}:{sensor}",
                "imageName": f"{r['capture_id']} {sensor}",
                "imageFileName": Path(rel).name,
                "imageURL": rel,
                "mimeType": mimetypes.guess_type(rel)[0] or "application/octet-stream",
                "imageTimeStamp": when,
                "observationUnitDbId": r["plot_id"],
                "observationDbIds": by_capture.get(r["capture_id"], []),
                "descriptiveOntologyTerms": [sensor],
                "description": f"{sensor} image of capture {r['capture_id']}",
                "additionalInfo": {"capture_id": r["capture_id"], "sensor": sensor},
            }
            if path.is_file():
                doc["imageFileSize"] = path.stat().st_size
                shape = _tiff_shape(path)
                if shape:
                    doc["imageHeight"], doc["imageWidth"] = shape
            out.append(doc)
    return out


def _tiff_shape(path: Path) -> tuple[int, int] | None:
    try:
        import tifffile

        with tifffile.TiffFile(path) as tf:
            shape = tf.pages[0].shape
        return int(shape[0]), int(shape[1])
    except Exception:  # noqa: BLE001 - an unreadable image keeps its document, without size
        return None


def write_brapi(bundle: Bundle, folder: Path) -> list[Path]:
    """Write the BrAPI documents and the provenance into ``folder``."""
    docs = build_documents(bundle)
    written = []
    for name, items in docs.items():
        path = folder / f"{name}.json"
        path.write_text(json.dumps(items, indent=1, ensure_ascii=False) + "\n")
        written.append(path)
    path = folder / "provenance.json"
    path.write_text(json.dumps(bundle.provenance, indent=2) + "\n")
    written.append(path)
    return written
