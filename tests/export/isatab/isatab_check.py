"""Validate or summarise an ISA-Tab folder with ``isatools``; JSON on stdout.

Runs in the isolated virtual environment built by ``conftest.py`` (``.venv-isatab/``):
isatools pins numpy and pandas versions that clash with the project's, so it is never
imported into the test process. Standard library and isatools only.

Usage::

    python isatab_check.py validate FOLDER [--config miappe|isatools|CONFIG_DIR]
    python isatab_check.py load FOLDER
    python isatab_check.py serve        # JSON requests on stdin, one per line

``FOLDER`` must hold exactly one investigation file ``i_*.txt``. ``validate`` prints the
report of ``isatools.isatab.validate`` (``errors``, ``warnings``, ``info`` as isatools gives
them, ``validation_finished``) plus ``log`` (the validator's log records: some problems, such
as undeclared protocol parameters, are only logged) and ``stdout`` (what isatools printed,
e.g. a rule that crashed). ``load`` prints a summary of what ``isatools.isatab.load`` parsed.

``--config``: ``miappe`` (default) is isatools' bundled configurations with the study-sample
configuration replaced by a MIAPPE one (Growth protocol between Source Name and Sample Name)
and assay configurations for measurement type ``phenotyping`` and technology type
``<level> level analysis`` (level: study, block, sub-block, plot, sub-plot, pot, plant), as
the MIAPPE ISA-Tab guidance prescribes; isatools knows neither, and rejects a phenotyping
assay with error 4002. ``isatools`` is the bundled configurations only; any other value is a
configuration directory.

``serve`` reads ``{"id": ..., "command": "validate"|"load", "folder": ..., "config": ...}``
lines and answers each with one line ``{"id": ..., "ok": true, "result": {...}}`` or
``{"id": ..., "ok": false, "error": "..."}``, so that isatools (about 15 s to import) is
imported once per test session. A command-line run prints the result itself, or
``{"error": "..."}`` with exit status 2.
"""

from __future__ import annotations

import argparse
import atexit
import contextlib
import io
import json
import logging
import shutil
import sys
import tempfile
import traceback
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

warnings.filterwarnings("ignore")  # pkg_resources deprecation noise from isatools' imports

#: Observation unit levels of the MIAPPE ISA-Tab guidance; one assay configuration each.
OBSERVATION_UNIT_LEVELS = ("study", "block", "sub-block", "plot", "sub-plot", "pot", "plant")
CONFIG_NS = "http://www.ebi.ac.uk/bii/isatab_configuration#"
_config_dirs: dict[str, str] = {}


class CheckError(Exception):
    """The request cannot be carried out (not a validation finding)."""


def find_investigation(folder: str | Path) -> Path:
    folder = Path(folder)
    if not folder.is_dir():
        raise CheckError(f"{folder}: no such folder")
    found = sorted(folder.glob("i_*.txt"))
    if len(found) != 1:
        names = ", ".join(p.name for p in found) or "none"
        raise CheckError(
            f"{folder}: expected exactly one i_*.txt investigation file, found {names}"
        )
    return found[0]


# -- configurations -------------------------------------------------------------------------


def _field(parent, header, data_type="String", required=False, file_field=False, values=None):
    el = ET.SubElement(
        parent,
        "field",
        {
            "header": header,
            "data-type": data_type,
            "is-file-field": str(file_field).lower(),
            "is-multiple-value": "false",
            "is-required": str(required).lower(),
            "is-hidden": "false",
            "is-forced-ontology": "false",
        },
    )
    ET.SubElement(el, "description").text = header
    ET.SubElement(el, "default-value").text = ""
    if values:
        ET.SubElement(el, "list-values").text = ",".join(values)


def _protocol(parent, protocol_type):
    ET.SubElement(parent, "protocol-field", {"protocol-type": protocol_type})


def _configuration(table_name, measurement, technology, assay):
    root = ET.Element("isatab-config-file", {"xmlns": CONFIG_NS})
    attrs = {"table-name": table_name}
    if assay:
        attrs.update({"isatab-assay-type": "generic_assay", "isatab-conversion-target": "generic"})
    cfg = ET.SubElement(root, "isatab-configuration", attrs)
    for tag, label in (("measurement", measurement), ("technology", technology)):
        ET.SubElement(
            cfg, tag, {"term-label": label, "term-accession": "", "source-abbreviation": ""}
        )
    return root, cfg


def _write(root, path: Path) -> None:
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)


def miappe_study_config(path: Path) -> None:
    """Study-sample table: biological material (Source), Growth protocol, observation unit."""
    root, cfg = _configuration("miappe_study_sample", "[Sample]", "", assay=False)
    _field(cfg, "Source Name", required=True)
    _field(cfg, "Characteristics[Organism]", required=True)
    _protocol(cfg, "Growth")
    _field(cfg, "Sample Name", required=True)
    _field(
        cfg, "Characteristics[Observation Unit Type]", "List", True, values=OBSERVATION_UNIT_LEVELS
    )
    ET.SubElement(cfg, "structured-field", {"name": "factors"})
    _write(root, path)


def miappe_assay_config(path: Path, level: str) -> None:
    """Phenotyping assay table of one observation unit level."""
    name = f"phenotyping_{level}_level"
    root, cfg = _configuration(name, "phenotyping", f"{level} level analysis", assay=True)
    _field(cfg, "Sample Name", required=True)
    _protocol(cfg, "Phenotyping")
    _field(cfg, "Assay Name", required=True)
    _field(cfg, "Raw Data File", required=True, file_field=True)
    _protocol(cfg, "Data Transformation")
    _field(cfg, "Derived Data File", file_field=True)
    _write(root, path)


def config_dir(config: str) -> str:
    """Directory of ISA configuration XMLs for ``config`` (see the module docstring)."""
    from isatools.isatab import default_config_dir

    if config == "isatools":
        return default_config_dir
    if config != "miappe":
        if not Path(config).is_dir():
            raise CheckError(f"--config {config}: not miappe, isatools or a directory")
        return config
    if config not in _config_dirs:
        target = Path(tempfile.mkdtemp(prefix="isatab-miappe-config-"))
        atexit.register(shutil.rmtree, target, True)
        for xml in Path(default_config_dir).glob("*.xml"):
            if xml.name != "studySample.xml":
                shutil.copy(xml, target / xml.name)
        miappe_study_config(target / "miappe_study_sample.xml")
        for level in OBSERVATION_UNIT_LEVELS:
            miappe_assay_config(target / f"phenotyping_{level}_level.xml", level)
        _config_dirs[config] = str(target)
    return _config_dirs[config]


# -- commands -------------------------------------------------------------------------------


class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.INFO)
        self.lines: list[str] = []

    def emit(self, record):
        self.lines.append(f"{record.levelname}: {record.getMessage()}")


def validate(folder: str | Path, config: str = "miappe") -> dict:
    from isatools import isatab
    from isatools.utils import utf8_text_file_open

    investigation = find_investigation(folder)
    configs = config_dir(config)
    logger = logging.getLogger("isatools")
    records = _Records()
    logger.addHandler(records)
    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed), utf8_text_file_open(str(investigation)) as fp:
            report = isatab.validate(fp, config_dir=configs, log_level=logging.INFO)
    finally:
        logger.removeHandler(records)
    result = {k: report.get(k, []) for k in ("errors", "warnings", "info")}
    result["validation_finished"] = report.get("validation_finished")
    result.update(
        investigation=investigation.name,
        config=config,
        log=records.lines,
        stdout=printed.getvalue(),
    )
    return result


def _term(annotation) -> str:
    """The label of an isatools OntologyAnnotation (or of a plain string)."""
    if annotation is None:
        return ""
    return str(getattr(annotation, "term", annotation) or "")


def _annotation(annotation) -> dict:
    source = getattr(annotation, "term_source", "")
    return {
        "term": _term(annotation),
        "accession": str(getattr(annotation, "term_accession", "") or ""),
        "source": str(getattr(source, "name", source) or ""),
    }


def _comments(obj) -> dict:
    return {c.name: c.value for c in getattr(obj, "comments", None) or []}


def _person(p) -> dict:
    return {
        "last_name": p.last_name,
        "first_name": p.first_name,
        "email": p.email,
        "affiliation": p.affiliation,
        "roles": [_term(r) for r in p.roles],
        "comments": _comments(p),
    }


def _characteristics(material) -> dict:
    return {_term(c.category): _term(c.value) for c in material.characteristics}


def _assay(assay) -> dict:
    return {
        "filename": assay.filename,
        "measurement_type": _term(assay.measurement_type),
        "technology_type": _term(assay.technology_type),
        "technology_platform": assay.technology_platform,
        "samples": len(assay.samples),
        "process_sequence": len(assay.process_sequence),
        "data_files": len(assay.data_files),
        "data_file_names": sorted({f.filename for f in assay.data_files}),
        "data_file_labels": sorted({f.label for f in assay.data_files}),
        "comments": _comments(assay),
    }


def _study(study) -> dict:
    return {
        "identifier": study.identifier,
        "title": study.title,
        "description": study.description,
        "filename": study.filename,
        "sources": len(study.sources),
        "source_names": [s.name for s in study.sources],
        "source_characteristics": {s.name: _characteristics(s) for s in study.sources},
        "samples": len(study.samples),
        "sample_names": [s.name for s in study.samples],
        "sample_characteristics": {s.name: _characteristics(s) for s in study.samples},
        "sample_factor_values": {
            s.name: {fv.factor_name.name: _term(fv.value) for fv in s.factor_values}
            for s in study.samples
        },
        "process_sequence": len(study.process_sequence),
        "assays": [_assay(a) for a in study.assays],
        "design_descriptors": [
            {**_annotation(d), "comments": _comments(d)} for d in study.design_descriptors
        ],
        "factors": [
            {"name": f.name, "type": _annotation(f.factor_type), "comments": _comments(f)}
            for f in study.factors
        ],
        "protocols": [
            {
                "name": p.name,
                "type": _term(p.protocol_type),
                "description": p.description,
                "uri": p.uri,
                "parameters": [t for q in p.parameters if (t := _term(q.parameter_name))],
                "comments": _comments(p),
            }
            for p in study.protocols
        ],
        "contacts": [_person(p) for p in study.contacts],
        "publications": [getattr(p, "doi", "") for p in study.publications],
        "comments": _comments(study),
    }


def load(folder: str | Path) -> dict:
    from isatools import isatab
    from isatools.utils import utf8_text_file_open

    investigation = find_investigation(folder)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed), utf8_text_file_open(str(investigation)) as fp:
        inv = isatab.load(fp)
    return {
        "investigation": investigation.name,
        "identifier": inv.identifier,
        "title": inv.title,
        "description": inv.description,
        "submission_date": inv.submission_date,
        "public_release_date": inv.public_release_date,
        "ontology_sources": [o.name for o in inv.ontology_source_references],
        "contacts": [_person(p) for p in inv.contacts],
        "publications": [getattr(p, "doi", "") for p in inv.publications],
        "comments": _comments(inv),
        "studies": [_study(s) for s in inv.studies],
        "stdout": printed.getvalue(),
    }


def run(command: str, folder: str, config: str = "miappe") -> dict:
    if command == "validate":
        return validate(folder, config)
    if command == "load":
        return load(folder)
    raise CheckError(f"unknown command {command!r}")


def _dumps(obj) -> str:
    return json.dumps(obj, default=str)


def serve(stdin=None, stdout=None) -> int:
    stdin = stdin or sys.stdin
    stdout = stdout or sys.stdout
    for line in stdin:
        if not line.strip():
            continue
        request: dict = {}
        try:
            request = json.loads(line)
            result = run(request["command"], request["folder"], request.get("config", "miappe"))
            answer = {"id": request.get("id"), "ok": True, "result": result}
        except CheckError as exc:
            answer = {"id": request.get("id"), "ok": False, "error": str(exc)}
        except Exception:  # report, keep serving
            answer = {"id": request.get("id"), "ok": False, "error": traceback.format_exc()}
        stdout.write(_dumps(answer) + "\n")
        stdout.flush()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_validate = sub.add_parser("validate", help="validate an ISA-Tab folder")
    p_validate.add_argument("folder")
    p_validate.add_argument("--config", default="miappe")
    p_load = sub.add_parser("load", help="summarise an ISA-Tab folder as parsed by isatools")
    p_load.add_argument("folder")
    sub.add_parser("serve", help="answer JSON requests on stdin, one per line")
    args = parser.parse_args(argv)
    if args.command == "serve":
        return serve()
    try:
        result = run(args.command, args.folder, getattr(args, "config", "miappe"))
    except CheckError as exc:
        print(_dumps({"error": str(exc)}))
        return 2
    print(_dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
