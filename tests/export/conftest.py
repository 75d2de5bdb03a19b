"""Offline validators of BrAPI v2.1 documents against the official schemas.

The schemas are the shared data set ``brapi_v2.1/`` (see its ``SOURCE.md``), in two families:

``openapi/``  (fixture :func:`brapi_openapi`)
    The wire format: OpenAPI 3.0 YAML files whose schema objects live under
    ``components.schemas``. All files share one namespace (a ``$ref`` is always
    ``#/components/schemas/Name``, whichever file defines ``Name``), so the schemas of every
    file are merged into one document, registered under :data:`OPENAPI_URI`; a name defined
    twice is an error. Each schema object is converted to JSON Schema 2020-12, walking only
    schema positions (``properties``, ``items``, ``additionalProperties``, ``not``,
    ``allOf``/``anyOf``/``oneOf``), so a property called ``type`` or ``example`` stays intact:

    - ``nullable: true`` accepts ``null`` for the whole schema object, whatever else it holds
      (the reading of OpenAPI 3.0.0, "allows sending a null value for the defined schema"):
      with a plain ``type`` the type becomes ``[type, "null"]`` and ``null`` is appended to an
      ``enum``; beside ``$ref``, ``allOf``, ``anyOf``, ``oneOf``, ``not`` or without ``type``
      the object becomes ``anyOf: [{type: null}, <object>]``. ``nullable: false`` or absent:
      ``null`` is accepted only where the schema allows it otherwise. (No v2.1 file uses
      ``nullable``: in the wire format no field accepts ``null``.)
    - ``$ref``: its other fields are dropped (OpenAPI 3.0: a Reference Object's other fields
      are ignored), except ``nullable`` (above). None occur in v2.1.
    - ``discriminator`` with a ``mapping`` (only ``geoJSON.geometry``): kept ``oneOf`` plus,
      per mapping entry, ``if: {<propertyName>: const <key>} then: {$ref: <target>}``, so
      ``{"type": "Polygon", "coordinates": [4.7, 50.6]}`` is no longer accepted as a point.
    - boolean ``exclusiveMinimum``/``exclusiveMaximum`` become the 2020-12 numeric form.
    - ``x-*`` extensions (``x-brapi-metadata``) are dropped; ``example``, ``deprecated``,
      ``readOnly``, ``writeOnly``, ``default``, ``title``, ``description`` are kept as
      annotations (validation ignores them; ``required`` is not relaxed for ``readOnly``).
    - everything else (``type``, ``properties``, ``required``, ``items``, ``enum``,
      ``pattern``, ``minItems``, ``format``, ``additionalProperties``) means the same in both.

``json_schema/``  (fixture :func:`brapi_datamodel`)
    The data model, JSON Schema 2020-12, one file per entity with the schemas under
    ``$defs`` and relative cross-file ``$ref`` s written from the files' places on disk. The
    files' own ``$id`` s do not match those places (``GeoJSONGeometry.json`` and
    ``AdditionalInfo.json`` share one; ``Variable.json`` claims ``BrAPI-Phenotyping/``), so
    each file is registered under its ``file://`` URI with ``$id`` replaced by it (and
    ``$schema`` dropped: it names ``http://`` instead of ``https://``). Entities are the
    ``$defs`` names (``Study``, ``ObservationUnitPosition``, ``Scale``...) and the file stems
    (``VarientRequest`` -> its ``VariantRequest``). A ``$ref`` that resolves to nothing (in
    v2.1: ``Scale.validValues.items`` -> ``Scale.json#/$defs/ValidValue``) is replaced by the
    keyword ``x-unresolvable-ref``, which rejects any value there with a message naming it.

Formats: ``date`` (the library's check) and ``date-time`` (RFC 3339, below: ``T``, seconds and
a ``Z`` or ``+hh:mm`` offset required) are checked; ``uri`` and ``binary`` are not (the checks
need packages the project does not install).

Messages read ``<JSON path>: <message>``, e.g. ``$.scale: 'scaleDbId' is a required
property``; for a failed ``anyOf``/``oneOf`` the closest sub-error is appended.
"""

from __future__ import annotations

import difflib
import json
import re
from collections.abc import Callable, Iterator, Mapping
from datetime import datetime
from pathlib import Path
from typing import Any
from urllib.parse import urljoin

import pytest
import yaml
from jsonschema import Draft202012Validator, FormatChecker, ValidationError, validators
from jsonschema.exceptions import best_match
from jsonschema.protocols import Validator
from referencing import Registry
from referencing.exceptions import Unresolvable
from referencing.jsonschema import DRAFT202012

#: Folder of the BrAPI schemas inside the shared data.
BRAPI = "brapi_v2.1"
#: URI of the merged ``components.schemas`` of the OpenAPI files.
OPENAPI_URI = "urn:brapi-v2.1:openapi"
#: Keyword that stands in for a ``$ref`` resolving to nothing.
UNRESOLVABLE = "x-unresolvable-ref"

_DATE_TIME = re.compile(
    r"(\d{4}-\d{2}-\d{2})[Tt](\d{2}:\d{2}):(\d{2})(\.\d+)?([Zz]|[+-](?:[01]\d|2[0-3]):[0-5]\d)"
)
FORMATS = FormatChecker(formats=["date"])


@FORMATS.checks("date-time")
def is_date_time(instance: object) -> bool:
    """RFC 3339 ``date-time`` (leap second ``:60`` allowed); non-strings pass."""
    if not isinstance(instance, str):
        return True
    match = _DATE_TIME.fullmatch(instance)
    if match is None:
        return False
    date, hour_minute, second = match.group(1, 2, 3)
    try:
        datetime.fromisoformat(f"{date}T{hour_minute}:{min(int(second), 59):02d}")
    except ValueError:
        return False
    return int(second) <= 60


def _unresolvable(
    validator: Any, ref: str, instance: Any, schema: Any
) -> Iterator[ValidationError]:
    yield ValidationError(f"schema bug: $ref {ref!r} resolves to nothing, no value can be checked")


#: Draft 2020-12 plus :data:`UNRESOLVABLE`.
BrapiValidator = validators.extend(Draft202012Validator, {UNRESOLVABLE: _unresolvable})

_SCHEMA = ("items", "additionalProperties", "not")
_SCHEMA_LIST = ("allOf", "anyOf", "oneOf")
_COMBINED = ("$ref", *_SCHEMA_LIST, "not")
_NULL = {"type": "null"}


def openapi_to_json_schema(schema: Any) -> Any:
    """Convert one OpenAPI 3.0 schema object to JSON Schema 2020-12 (rules: module docstring).

    Parameters
    ----------
    schema
        The schema object (a mapping; a boolean, e.g. ``additionalProperties: false``, passes
        unchanged). ``$ref`` s are kept as written.

    Returns
    -------
    Any
        A new schema; the input is not modified.
    """
    if not isinstance(schema, Mapping):
        return schema
    if "$ref" in schema:
        out: dict[str, Any] = {"$ref": schema["$ref"]}
    else:
        out = {}
        for key, value in schema.items():
            if key == "nullable" or key == "discriminator" or key.startswith("x-"):
                continue
            if key in _SCHEMA:
                out[key] = openapi_to_json_schema(value)
            elif key in _SCHEMA_LIST:
                out[key] = [openapi_to_json_schema(v) for v in value]
            elif key == "properties":
                out[key] = {name: openapi_to_json_schema(v) for name, v in value.items()}
            else:
                out[key] = value
        for bound, exclusive in (("minimum", "exclusiveMinimum"), ("maximum", "exclusiveMaximum")):
            if isinstance(out.get(exclusive), bool) and out.pop(exclusive) and bound in out:
                out[exclusive] = out.pop(bound)
        discriminator = schema.get("discriminator") or {}
        prop = discriminator.get("propertyName")
        for key, target in (discriminator.get("mapping") or {}).items():
            when = {"properties": {prop: {"const": key}}, "required": [prop]}
            out.setdefault("allOf", []).append({"if": when, "then": {"$ref": target}})
    if schema.get("nullable") is True:
        if "type" not in out or any(k in out for k in _COMBINED):
            return {"anyOf": [dict(_NULL), out]}
        types = [out["type"]] if isinstance(out["type"], str) else list(out["type"])
        out["type"] = [*types, "null"] if "null" not in types else types
        if "enum" in out and None not in out["enum"]:
            out["enum"] = [*out["enum"], None]
    return out


def _message(error: ValidationError) -> str:
    text = f"{error.json_path}: {error.message}"
    if error.context:  # the null branch of a nullable anyOf is not the interesting one
        closest = best_match([e for e in error.context if e.schema != _NULL] or error.context)
        text += f" (closest: {closest.json_path}: {closest.message})"
    return text


class BrapiSchemas:
    """Validators of one BrAPI schema family, by entity name.

    Parameters
    ----------
    family
        ``"openapi"`` or ``"json_schema"`` (for messages).
    entities
        Entity name -> absolute URI (with a JSON-pointer fragment) of its schema.
    documents
        Registered URI -> schema document (converted, as validated).
    """

    def __init__(self, family: str, entities: Mapping[str, str], documents: Mapping[str, Any]):
        self.family = family
        self.entities = dict(sorted(entities.items()))
        self.documents = dict(documents)
        self.registry: Registry = Registry().with_resources(
            (uri, DRAFT202012.create_resource(doc)) for uri, doc in self.documents.items()
        )
        self._validators: dict[str, Validator] = {}

    @property
    def names(self) -> list[str]:
        """The entity names, sorted."""
        return list(self.entities)

    def uri(self, entity: str) -> str:
        """Absolute URI of ``entity`` 's schema; :class:`LookupError` naming close names if
        there is no such entity."""
        if entity not in self.entities:
            folded = [n for n in self.entities if n.lower() == entity.lower()]
            close = folded + difflib.get_close_matches(entity, self.entities, n=6, cutoff=0.6)
            hint = f"; close names: {', '.join(dict.fromkeys(close))}" if close else ""
            raise LookupError(
                f"no BrAPI {self.family} schema {entity!r} ({len(self.entities)} known){hint}"
            )
        return self.entities[entity]

    def schema(self, entity_or_uri: str) -> Any:
        """The (converted) schema node of an entity name or of an absolute URI."""
        uri = entity_or_uri if ":" in entity_or_uri else self.uri(entity_or_uri)
        return self.registry.resolver().lookup(uri).contents

    def errors(self, entity: str, doc: Any) -> list[str]:
        """Messages (``<JSON path>: <message>``) of everything wrong in ``doc`` as ``entity``.

        Parameters
        ----------
        entity
            Schema name, e.g. ``"Study"``, ``"ObservationVariableNewRequest"`` (see
            :attr:`names`).
        doc
            The JSON document (as loaded: dicts, lists, str, int, float, bool, None).

        Returns
        -------
        list of str
            Empty when ``doc`` is valid; sorted by path.
        """
        return self.errors_at(self.uri(entity), doc)

    def errors_at(self, uri: str, doc: Any) -> list[str]:
        """Like :meth:`errors`, against any schema node given by its absolute URI."""
        if uri not in self._validators:
            self._validators[uri] = BrapiValidator(
                {"$ref": uri}, registry=self.registry, format_checker=FORMATS
            )
        found = self._validators[uri].iter_errors(doc)
        ordered = sorted(found, key=lambda e: (e.json_path, e.message))
        return list(dict.fromkeys(_message(e) for e in ordered))  # allOf branches repeat some


def openapi_schemas(components: Mapping[str, Any]) -> BrapiSchemas:
    """Validators of OpenAPI 3.0 ``components.schemas`` (name -> schema object), converted."""
    converted = {name: openapi_to_json_schema(s) for name, s in components.items()}
    return BrapiSchemas(
        "openapi",
        {name: f"{OPENAPI_URI}#/components/schemas/{name}" for name in converted},
        {OPENAPI_URI: {"components": {"schemas": converted}}},
    )


def load_openapi(folder: Path) -> BrapiSchemas:
    """:func:`openapi_schemas` of every ``*.yaml`` below ``folder``, merged."""
    components: dict[str, Any] = {}
    where: dict[str, Path] = {}
    for path in sorted(folder.rglob("*.yaml")):
        doc = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        for name, schema in ((doc.get("components") or {}).get("schemas") or {}).items():
            if name in components:
                raise ValueError(f"schema {name!r} defined in {where[name]} and {path}")
            components[name], where[name] = schema, path
    return openapi_schemas(components)


def _refs(node: Any) -> Iterator[dict[str, Any]]:
    """Every mapping holding a ``$ref`` below ``node``."""
    if isinstance(node, dict):
        if isinstance(node.get("$ref"), str):
            yield node
        for value in node.values():
            yield from _refs(value)
    elif isinstance(node, list):
        for value in node:
            yield from _refs(value)


def load_datamodel(folder: Path) -> BrapiSchemas:
    """Validators of the data-model JSON Schemas below ``folder`` (rules: module docstring)."""
    documents: dict[str, Any] = {}
    entities: dict[str, str] = {}
    stems: dict[str, str] = {}
    for path in sorted(folder.rglob("*.json")):
        uri = path.as_uri()
        doc = json.loads(path.read_text(encoding="utf-8"))
        doc.pop("$schema", None)
        documents[uri] = doc | {"$id": uri}
        for name in doc.get("$defs", {}):
            if name in entities:
                raise ValueError(f"$defs {name!r} in both {entities[name]} and {path}")
            entities[name] = f"{uri}#/$defs/{name}"
        if doc.get("$defs"):
            stems[path.stem] = f"{uri}#/$defs/{next(iter(doc['$defs']))}"
    resolver = BrapiSchemas("json_schema", entities, documents).registry.resolver()
    for uri, doc in documents.items():
        for node in list(_refs(doc)):
            try:
                resolver.lookup(urljoin(uri, node["$ref"]))
            except Unresolvable:
                node[UNRESOLVABLE] = node.pop("$ref")
    return BrapiSchemas("json_schema", stems | entities, documents)


@pytest.fixture(scope="session")
def brapi_openapi(shared_data: Path) -> BrapiSchemas:
    """BrAPI v2.1 wire-format validators: ``brapi_openapi.errors("Study", doc)`` -> messages.

    Entities: every name of the OpenAPI files' ``components.schemas`` (``Study``,
    ``StudyNewRequest``, ``ObservationUnit``, ``ObservationVariable``, ``Observation``,
    ``Image``, ``Trial``, ``Location``, ``Event``...; no ``Germplasm``: the copy holds
    BrAPI-Core and BrAPI-Phenotyping only).
    """
    return load_openapi(shared_data / BRAPI / "openapi")


@pytest.fixture(scope="session")
def brapi_datamodel(shared_data: Path) -> BrapiSchemas:
    """BrAPI v2.1 data-model validators: ``brapi_datamodel.errors("Study", doc)`` -> messages.

    Entities: the ``$defs`` names and file stems of ``json_schema/`` (``Study``,
    ``ObservationUnit``, ``ObservationVariable``, ``Observation``, ``Image``, ``Germplasm``...).
    """
    return load_datamodel(shared_data / BRAPI / "json_schema")


@pytest.fixture(scope="session")
def openapi_validators() -> Callable[[Mapping[str, Any]], BrapiSchemas]:
    """:func:`openapi_schemas`: validators of inline OpenAPI ``components.schemas`` (tests of
    the conversion; needs no data)."""
    return openapi_schemas


@pytest.fixture(scope="session")
def demo_campaign(tmp_path_factory) -> Path:
    """campaign.toml of the demo's trial (the simulator's ``small`` preset, seed 0: 2 plots x 2
    dates x 2 captures and the panel captures, with its ``[study]``) at 10 % resolution, run
    and analysed once per session (~50 s on 2 cores)."""
    from phenofuse.agronomy.campaign import analyse_campaign
    from phenofuse.pipeline.runner import run_campaign
    from phenofuse.simulate import simulate_campaign

    folder = tmp_path_factory.mktemp("export") / "demo"
    path = simulate_campaign(folder, preset="small", seed=0, resolution_scale=0.1)
    run_campaign(path, workers=1, progress=False, report=False)
    analyse_campaign(path)
    return path
