"""The BrAPI v2.1 validators of tests/export/conftest.py pass good documents and name what is
wrong in bad ones, for the wire format (OpenAPI, ``brapi_openapi``) and the data model (JSON
Schema, ``brapi_datamodel``); they also pin where the two families disagree."""

from __future__ import annotations

import copy
from typing import Any
from urllib.parse import urldefrag, urljoin

import pytest
import yaml

# Minimal documents that pass BOTH families: the required fields plus the common fields of a
# wheat phenotyping export, leaving out the fields whose shapes the families disagree on
# (observationUnitPosition, scale.validValues, ontologyReference: see the tests at the end).
STUDY: dict[str, Any] = {
    "studyDbId": "GBX23-WW-N",
    "studyName": "Winter wheat nitrogen trial, Gembloux 2023",
    "studyType": "Phenotyping",
    "studyDescription": "12 winter wheat cultivars under 3 nitrogen rates, imaged weekly "
    "with a close-range multispectral, thermal and stereo rig from tillering to maturity",
    "commonCropName": "Wheat",
    "trialDbId": "GBX23-WW",
    "trialName": "Winter wheat 2022-2023",
    "locationDbId": "GBX-F7",
    "locationName": "Gembloux experimental farm, field 7",
    "startDate": "2023-03-01T00:00:00Z",
    "endDate": "2023-07-20T00:00:00Z",
    "seasons": ["2023"],
    "observationVariableDbIds": ["CO_321:0001302"],
    "observationUnitsDescription": "plots of 6 rows 0.15 m apart, 6 m long, 250 seeds/m2",
    "growthFacility": {"description": "field environment condition"},
}
OBSERVATION_UNIT: dict[str, Any] = {
    "observationUnitDbId": "GBX23-WW-N-P101",
    "observationUnitName": "plot 101",
    "studyDbId": "GBX23-WW-N",
    "studyName": "Winter wheat nitrogen trial, Gembloux 2023",
    "trialDbId": "GBX23-WW",
    "locationDbId": "GBX-F7",
    "germplasmDbId": "cv-Apache",
    "germplasmName": "Apache",
    # treatmentDbId: required by the data model, an extra field for the wire format
    "treatments": [
        {"treatmentDbId": "N1", "factor": "nitrogen fertilization", "modality": "60 kg N/ha"}
    ],
}
# Crop Ontology wheat (CO_321) variable PH_M_m: plant height measured on culms, in m.
OBSERVATION_VARIABLE: dict[str, Any] = {
    "observationVariableDbId": "CO_321:0001302",
    "observationVariableName": "PH_M_m",
    "commonCropName": "Wheat",
    "growthStage": "DS75-DS89",
    "trait": {
        "traitDbId": "CO_321:0000020",
        "traitName": "Plant height",
        "traitClass": "Agronomical traits",
        "traitDescription": "Height of plant from ground to top of spike, excluding awns.",
        "entity": "Plant",
        "attribute": "Height",
        "mainAbbreviation": "PH",
    },
    "method": {
        "methodDbId": "CO_321:0000241",
        "methodName": "PH Measurement",
        "methodClass": "Measurement",
        "description": "Measure the length of individual culms from soil surface to the tip "
        "of the spike (do not include awn).",
    },
    "scale": {
        "scaleDbId": "CO_321:0000813",
        "scaleName": "m",
        "dataType": "Numerical",
        "decimalPlaces": 2,
        "units": "m",
    },
}
OBSERVATION: dict[str, Any] = {
    "observationDbId": "GBX23-WW-N-P101-PH-20230614",
    "observationUnitDbId": "GBX23-WW-N-P101",
    "observationUnitName": "plot 101",
    "observationVariableDbId": "CO_321:0001302",
    "observationVariableName": "PH_M_m",
    "studyDbId": "GBX23-WW-N",
    "germplasmDbId": "cv-Apache",
    "germplasmName": "Apache",
    "observationTimeStamp": "2023-06-14T10:32:00+02:00",
    "value": "0.82",
    "collector": "phenofuse",
    "season": {"seasonDbId": "2023", "seasonName": "2023", "year": 2023},
}
IMAGE: dict[str, Any] = {
    "imageDbId": "GBX23-C0042-ms800",
    "imageName": "C0042 800 nm",
    "imageFileName": "C0042_ms800.tif",
    "imageFileSize": 2457844,
    "imageWidth": 1280,
    "imageHeight": 960,
    "mimeType": "image/tiff",
    "imageTimeStamp": "2023-06-14T10:31:12+02:00",
    "imageURL": "https://data.example.org/gbx23/images/C0042_ms800.tif",
    "description": "MicaSense RedEdge 800 nm band, nadir, 1.5 m above the canopy",
    "observationUnitDbId": "GBX23-WW-N-P101",
    "observationDbIds": ["GBX23-WW-N-P101-PH-20230614"],
    # geoJSONDbId: required by the data model, an extra field for the wire format
    "imageLocation": {
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": [4.7045, 50.5638, 161.0]},
        "geoJSONDbId": "GBX23-C0042-ms800-location",
    },
}
DOCUMENTS = {
    "Study": STUDY,
    "ObservationUnit": OBSERVATION_UNIT,
    "ObservationVariable": OBSERVATION_VARIABLE,
    "Observation": OBSERVATION,
    "Image": IMAGE,
}
#: Top-level required fields; the families agree on them (test_required_lists_are_these).
REQUIRED = {
    "Study": ["studyDbId", "studyName"],
    "ObservationUnit": ["observationUnitDbId"],
    "ObservationVariable": [
        "observationVariableDbId",
        "observationVariableName",
        "trait",
        "method",
        "scale",
    ],
    "Observation": ["observationDbId"],
    "Image": ["imageDbId"],
}
FAMILIES = ("openapi", "json_schema")
DELETE = object()


@pytest.fixture(params=FAMILIES)
def brapi(request, brapi_openapi, brapi_datamodel):
    """Each family's validators in turn."""
    return {"openapi": brapi_openapi, "json_schema": brapi_datamodel}[request.param]


def edited(doc: dict[str, Any], path: str, value: Any = DELETE) -> dict[str, Any]:
    """A copy of ``doc`` with the field at dotted ``path`` set to ``value`` (or deleted)."""
    new = copy.deepcopy(doc)
    keys: list[Any] = [int(k) if k.isdigit() else k for k in path.split(".")]
    *parents, last = keys
    node = new
    for key in parents:
        node = node[key]
    if value is DELETE:
        del node[last]
    else:
        node[last] = value
    return new


def join(base: str, ref: str) -> str:
    """``ref`` resolved against ``base`` (also for ``urn:`` bases)."""
    return urldefrag(base).url + ref if ref.startswith("#") else urljoin(base, ref)


def required_fields(schemas, uri: str) -> set[str]:
    """The ``required`` of the schema at ``uri``, through its ``$ref`` / ``allOf`` chain."""
    node = schemas.schema(uri)
    if "$ref" in node:
        return required_fields(schemas, join(uri, node["$ref"]))
    found = set(node.get("required", []))
    for i, part in enumerate(node.get("allOf", [])):
        found |= required_fields(
            schemas, join(uri, part.get("$ref", f"#{urldefrag(uri).fragment}/allOf/{i}"))
        )
    return found


# --- documents that must pass ---------------------------------------------------------------


@pytest.mark.parametrize("entity", DOCUMENTS)
def test_documents_pass_both_families(brapi, entity):
    assert brapi.errors(entity, DOCUMENTS[entity]) == []


@pytest.mark.parametrize("entity", DOCUMENTS)
def test_required_fields_alone_pass(brapi, entity):
    doc = {k: v for k, v in DOCUMENTS[entity].items() if k in REQUIRED[entity]}
    assert brapi.errors(entity, doc) == []


@pytest.mark.parametrize("entity", DOCUMENTS)
def test_required_lists_are_these(brapi, entity):
    assert required_fields(brapi, brapi.uri(entity)) == set(REQUIRED[entity])


def test_new_requests_need_no_db_id(brapi_openapi):
    # The wire format's ...NewRequest (POST body) is the entity without its DbId.
    for entity in ("Study", "ObservationVariable"):
        doc = {k: v for k, v in DOCUMENTS[entity].items() if not k.endswith("DbId")}
        assert brapi_openapi.errors(f"{entity}NewRequest", doc) == []
        assert brapi_openapi.errors(entity, doc) == [
            f"$: '{entity[0].lower()}{entity[1:]}DbId' is a required property"
        ]


def schema_examples(node: Any, pointer: str = "") -> list[tuple[str, Any]]:
    """(JSON pointer, example) of every ``example`` at a schema position below ``node``."""
    if not isinstance(node, dict):
        return []
    found = [(pointer, node["example"])] if "example" in node else []
    for key in ("items", "additionalProperties", "not"):
        found += schema_examples(node.get(key), f"{pointer}/{key}")
    for key in ("allOf", "anyOf", "oneOf"):
        for i, sub in enumerate(node.get(key, [])):
            found += schema_examples(sub, f"{pointer}/{key}/{i}")
    for name, sub in (node.get("properties") or {}).items():
        found += schema_examples(sub, f"{pointer}/properties/{name}")
    return found


def refs_in(node: Any) -> list[str]:
    """Every ``$ref`` below ``node``."""
    if isinstance(node, dict):
        return [r for k, v in node.items() for r in ([v] if k == "$ref" else refs_in(v))]
    return [r for v in node for r in refs_in(v)] if isinstance(node, list) else []


def referenced(schemas, entity: str) -> set[str]:
    """``entity`` and every OpenAPI schema name it reaches through ``$ref`` s."""
    seen, todo = set(), [entity]
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            todo += [ref.rsplit("/", 1)[1] for ref in refs_in(schemas.schema(name))]
    return seen


@pytest.mark.parametrize("entity", DOCUMENTS)
def test_openapi_examples_pass(brapi_openapi, entity):
    # The component schemas hold no whole-object example for these entities, only examples of
    # single fields (and of Study.observationLevels, ObservationUnitPosition's level lists,
    # the geoJSON geometry...): each must pass its own schema, in every schema the entity uses.
    checked = 0
    for name in sorted(referenced(brapi_openapi, entity)):
        for pointer, example in schema_examples(brapi_openapi.schema(name)):
            assert brapi_openapi.errors_at(brapi_openapi.uri(name) + pointer, example) == [], (
                name,
                pointer,
            )
            checked += 1
    assert checked > 10


@pytest.mark.parametrize(
    ("file", "path", "entity"),
    [
        (
            "ObservationUnits/ObservationUnits_GET_POST_PUT.yaml",
            "/observationunits",
            "ObservationUnit",
        ),
        ("Observations/Observations_GET_POST_PUT.yaml", "/observations", "Observation"),
    ],
)
def test_openapi_whole_object_examples_pass(brapi_openapi, shared_data, file, path, entity):
    # The only whole-object examples: the PUT bodies {"<dbId>": NewRequest} of these two
    # endpoints (Study, ObservationVariable and Image have none). With the DbId from the key,
    # each is a valid entity too.
    spec = yaml.safe_load((shared_data / "brapi_v2.1/openapi/BrAPI-Phenotyping" / file).read_text())
    body = spec["paths"][path]["put"]["requestBody"]["content"]["application/json"]["schema"]
    assert body["additionalProperties"] == {"$ref": f"#/components/schemas/{entity}NewRequest"}
    assert len(body["example"]) == 2
    for key, doc in body["example"].items():
        assert brapi_openapi.errors(f"{entity}NewRequest", doc) == []
        db_id = f"{entity[0].lower()}{entity[1:]}DbId"
        assert brapi_openapi.errors(entity, doc | {db_id: key.strip("<>")}) == []


# --- documents that must fail, with the path named ------------------------------------------


@pytest.mark.parametrize(
    ("entity", "field"), [(e, f) for e, fields in REQUIRED.items() for f in fields]
)
def test_missing_required_field_is_named(brapi, entity, field):
    assert f"$: '{field}' is a required property" in brapi.errors(
        entity, edited(DOCUMENTS[entity], field)
    )


@pytest.mark.parametrize(
    ("entity", "path"),
    [
        ("ObservationVariable", "trait.traitName"),
        ("ObservationVariable", "method.methodName"),
        ("ObservationVariable", "scale.scaleName"),
        ("ObservationVariable", "scale.scaleDbId"),
        ("Observation", "season.seasonDbId"),
    ],
)
def test_missing_nested_required_field_is_named(brapi, entity, path):
    parent, field = path.rsplit(".", 1)
    assert brapi.errors(entity, edited(DOCUMENTS[entity], path)) == [
        f"$.{parent}: '{field}' is a required property"
    ]


@pytest.mark.parametrize(
    ("entity", "path", "value", "where", "expected"),
    [
        ("Observation", "value", 0.82, "$.value", "string"),
        ("Study", "studyName", 2023, "$.studyName", "string"),
        ("Study", "seasons.0", 2023, "$.seasons[0]", "string"),
        ("ObservationUnit", "observationUnitName", 101, "$.observationUnitName", "string"),
        ("Image", "imageWidth", "1280", "$.imageWidth", "integer"),
        ("Image", "imageFileSize", 2457844.5, "$.imageFileSize", "integer"),
        ("ObservationVariable", "scale.decimalPlaces", "2", "$.scale.decimalPlaces", "integer"),
        ("ObservationVariable", "trait", "Plant height", "$.trait", "object"),
    ],
)
def test_wrong_type_is_named(brapi, entity, path, value, where, expected):
    # e.g. "$.value: 0.82 is not of type 'string'" (data model: "... of type 'null', 'string'")
    errors = brapi.errors(entity, edited(DOCUMENTS[entity], path, value))
    assert len(errors) == 1, errors
    assert errors[0].startswith(f"{where}: {value!r} is not of type ")
    assert errors[0].endswith(f"'{expected}'")


@pytest.mark.parametrize("value", ["Numeric", "numerical", "Quantitative", ""])
def test_bad_scale_data_type_is_named(brapi, value):
    errors = brapi.errors(
        "ObservationVariable", edited(OBSERVATION_VARIABLE, "scale.dataType", value)
    )
    assert errors == [errors[0]] and errors[0].startswith(
        f"$.scale.dataType: {value!r} is not one of ['Code', 'Date', 'Duration', 'Nominal', "
        "'Numerical', 'Ordinal', 'Text'"
    )


@pytest.mark.parametrize(
    ("field", "value"), [("entryType", "CONTROL"), ("positionCoordinateXType", "COLUMN")]
)
def test_bad_position_enum_is_named(brapi_openapi, brapi_datamodel, field, value):
    # observationUnitPosition: one object in the wire format, a list in the data model.
    position = {"positionCoordinateX": "7", "positionCoordinateXType": "GRID_COL", field: value}
    wire = brapi_openapi.errors(
        "ObservationUnit", OBSERVATION_UNIT | {"observationUnitPosition": position}
    )
    model = brapi_datamodel.errors(
        "ObservationUnit", OBSERVATION_UNIT | {"observationUnitPosition": [position]}
    )
    assert len(wire) == 1 and len(model) == 1
    assert wire[0].startswith(f"$.observationUnitPosition.{field}: {value!r} is not one of [")
    assert model[0].startswith(f"$.observationUnitPosition[0].{field}: {value!r} is not one of [")


def test_mime_type_must_be_an_image(brapi):
    assert brapi.errors("Image", edited(IMAGE, "mimeType", "tiff")) == [
        "$.mimeType: 'tiff' does not match 'image/.*'"
    ]


@pytest.mark.parametrize(
    ("entity", "path"),
    [
        ("Study", "studyDescription"),
        ("Study", "startDate"),
        ("Observation", "value"),
        ("Observation", "observationTimeStamp"),
        ("Image", "imageFileName"),
        ("ObservationVariable", "scale.dataType"),
        ("ObservationUnit", "treatments"),
    ],
)
def test_wire_format_accepts_null_nowhere(brapi_openapi, entity, path):
    # No v2.1 OpenAPI file uses `nullable` (test_no_nullable_in_wire_format): null is an error.
    errors = brapi_openapi.errors(entity, edited(DOCUMENTS[entity], path, None))
    assert errors and all(e.startswith(f"$.{path}: None is not ") for e in errors), errors


def test_no_nullable_in_wire_format(shared_data):
    files = sorted((shared_data / "brapi_v2.1/openapi").rglob("*.yaml"))
    assert len(files) > 100
    assert not [f for f in files if "nullable" in f.read_text(encoding="utf-8")]


@pytest.mark.parametrize(
    ("entity", "path", "message"),
    [
        ("Study", "studyDbId", "$.studyDbId: None is not of type 'string'"),
        ("Study", "studyName", "$.studyName: None is not of type 'string'"),
        ("Study", "observationVariables", "$.observationVariables: None is not of type 'array'"),
        ("Image", "observations", "$.observations: None is not of type 'array'"),
        ("ObservationVariable", "trait", "$.trait: None is not of type 'object'"),
        ("ObservationVariable", "scale.scaleName", "$.scale.scaleName: None is not of type "),
    ],
)
def test_data_model_rejects_null_where_not_nullable(brapi_datamodel, entity, path, message):
    errors = brapi_datamodel.errors(entity, edited(DOCUMENTS[entity], path, None))
    assert len(errors) == 1 and errors[0].startswith(message), errors


@pytest.mark.parametrize(
    ("entity", "path"),
    [
        ("Study", "studyDescription"),
        ("Study", "startDate"),
        ("Study", "seasons"),
        ("Observation", "value"),
        ("Observation", "observationTimeStamp"),
        ("Image", "imageFileName"),
        ("Image", "imageTimeStamp"),
        ("Image", "imageURL"),
        ("Image", "mimeType"),
        ("ObservationUnit", "observationUnitName"),
        ("ObservationUnit", "treatments"),
        ("ObservationUnit", "treatments.0.modality"),
        ("ObservationVariable", "scale.dataType"),  # the enum lists null
        ("ObservationVariable", "scale.decimalPlaces"),
        ("ObservationVariable", "trait.traitDbId"),
    ],
)
def test_data_model_nullable_fields_accept_null(brapi_datamodel, entity, path):
    assert brapi_datamodel.errors(entity, edited(DOCUMENTS[entity], path, None)) == []


@pytest.mark.parametrize(
    "stamp",
    [
        "2023-06-14 10:32:00+02:00",  # space, not T
        "2023-06-14T10:32:00",  # no offset
        "2023-06-14T10:32+02:00",  # no seconds
        "2023-06-14",  # a date
        "2023-02-30T10:32:00Z",  # no such day
        "2023-06-14T24:00:00Z",
        "2023-06-14T10:32:00+2:00",
        "14/06/2023 10:32",
        "",
    ],
)
@pytest.mark.parametrize(
    ("entity", "field"),
    [("Observation", "observationTimeStamp"), ("Image", "imageTimeStamp"), ("Study", "startDate")],
)
def test_bad_date_time_is_named(brapi, entity, field, stamp):
    assert brapi.errors(entity, edited(DOCUMENTS[entity], field, stamp)) == [
        f"$.{field}: {stamp!r} is not a 'date-time'"
    ]


@pytest.mark.parametrize(
    "stamp",
    [
        "2023-06-14T08:32:00Z",
        "2023-06-14t08:32:00z",
        "2023-06-14T10:32:00.413+02:00",
        "2016-12-31T23:59:60Z",
    ],
)
def test_good_date_times_pass(brapi, stamp):
    assert brapi.errors("Observation", edited(OBSERVATION, "observationTimeStamp", stamp)) == []


def test_trial_dates_are_dates_in_the_wire_format(brapi_openapi, brapi_datamodel):
    trial = {"trialDbId": "GBX23-WW", "trialName": "Winter wheat 2022-2023"}
    assert brapi_openapi.errors("Trial", trial | {"startDate": "2022-10-18"}) == []
    assert brapi_openapi.errors("Trial", trial | {"startDate": "2022-10-18T00:00:00Z"}) == [
        "$.startDate: '2022-10-18T00:00:00Z' is not a 'date'"
    ]
    assert brapi_datamodel.errors("Trial", trial | {"startDate": "autumn 2022"}) == []


@pytest.mark.parametrize(
    ("family", "typo", "close"),
    [
        ("openapi", "ObservationVariabel", "ObservationVariable"),
        ("json_schema", "observationunit", "ObservationUnit"),
    ],
)
def test_unknown_entity_lists_close_names(brapi_openapi, brapi_datamodel, family, typo, close):
    schemas = brapi_openapi if family == "openapi" else brapi_datamodel
    with pytest.raises(
        LookupError, match=f"no BrAPI {family} schema '{typo}'.*close names: {close}"
    ):
        schemas.errors(typo, {})


def test_entity_names(brapi_openapi, brapi_datamodel):
    for name in (
        "Study",
        "StudyNewRequest",
        "ObservationUnit",
        "ObservationVariable",
        "Observation",
        "Image",
        "Trial",
        "Location",
        "Event",
        "Scale",
    ):
        assert name in brapi_openapi.names
    assert "Germplasm" not in brapi_openapi.names  # the copy holds BrAPI-Core and -Phenotyping
    for name in (
        "Study",
        "ObservationUnit",
        "ObservationUnitPosition",
        "Treatment",
        "Germplasm",
        "VarientRequest",
        "VariantRequest",
    ):
        assert name in brapi_datamodel.names


def test_every_ref_resolves(brapi_openapi, brapi_datamodel):
    for name in brapi_openapi.names:
        for ref in refs_in(brapi_openapi.schema(name)):
            brapi_openapi.schema(join(brapi_openapi.uri(name), ref))  # raises if it does not
    # the data model's one $ref to nothing, replaced by x-unresolvable-ref (conftest)
    text = {uri.rsplit("/", 1)[1]: repr(doc) for uri, doc in brapi_datamodel.documents.items()}
    assert [f for f, doc in text.items() if "x-unresolvable-ref" in doc] == ["Scale.json"]
    assert text["Scale.json"].count("x-unresolvable-ref") == 1


# --- the conversion of OpenAPI 3.0 idioms (no data needed) ----------------------------------

COMPONENTS: dict[str, Any] = {
    "Level": {
        "type": "object",
        "required": ["levelName"],
        "properties": {"levelName": {"type": "string"}},
    },
    "Thing": {
        "type": "object",
        "x-brapi-metadata": {"primaryModel": True},
        "properties": {
            "plain": {"type": "string", "example": "text"},
            "notNullable": {"type": "string", "nullable": False},
            "text": {"type": "string", "nullable": True},
            "kind": {"type": "string", "enum": ["A", "B"], "nullable": True},
            "level": {"$ref": "#/components/schemas/Level", "nullable": True},
            "levels": {"allOf": [{"$ref": "#/components/schemas/Level"}], "nullable": True},
            "noType": {"enum": ["A"], "nullable": True},
            "positive": {"type": "number", "minimum": 0, "exclusiveMinimum": True},
            "example": {"type": "integer"},  # a property may be called example
            "type": {"type": "string"},
        },
    },
}


ANY_OF = "is not valid under any of the given schemas"


@pytest.fixture
def things(openapi_validators):
    return openapi_validators(COMPONENTS)


@pytest.mark.parametrize("field", ["text", "kind", "level", "levels", "noType"])
def test_nullable_accepts_null(things, field):
    assert things.errors("Thing", {field: None}) == []


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("plain", None, "$.plain: None is not of type 'string'"),
        ("notNullable", None, "$.notNullable: None is not of type 'string'"),
        ("text", 3, "$.text: 3 is not of type 'string', 'null'"),
        ("kind", "C", "$.kind: 'C' is not one of ['A', 'B', None]"),
        (
            "level",
            {},
            f"$.level: {{}} {ANY_OF} (closest: $.level: 'levelName' is a required property)",
        ),
        (
            "levels",
            {"levelName": 3},
            f"$.levels: {{'levelName': 3}} {ANY_OF} (closest: $.levels.levelName: 3 is not of "
            "type 'string')",
        ),
        (
            "noType",
            "B",
            f"$.noType: 'B' {ANY_OF} (closest: $.noType: 'B' is not one of ['A'])",
        ),
        ("positive", 0, "$.positive: 0 is less than or equal to the minimum of 0"),
        ("example", "x", "$.example: 'x' is not of type 'integer'"),
        ("type", 1, "$.type: 1 is not of type 'string'"),
    ],
)
def test_conversion_keeps_constraints(things, field, value, message):
    assert things.errors("Thing", {field: value}) == [message]


def test_conversion_output(things):
    props = things.schema("Thing")["properties"]
    assert "x-brapi-metadata" not in things.schema("Thing")
    assert props["text"] == {"type": ["string", "null"]}
    assert props["kind"] == {"type": ["string", "null"], "enum": ["A", "B", None]}
    assert props["level"] == {"anyOf": [{"type": "null"}, {"$ref": "#/components/schemas/Level"}]}
    assert props["positive"] == {"type": "number", "exclusiveMinimum": 0}
    assert props["plain"] == {"type": "string", "example": "text"}  # kept, an annotation
    assert COMPONENTS["Thing"]["properties"]["text"]["nullable"] is True  # input untouched
    assert (
        things.errors("Thing", {"positive": 0.1, "text": "a", "level": {"levelName": "plot"}}) == []
    )


def test_discriminator_picks_the_geometry(brapi_openapi):
    # geoJSON.geometry: oneOf point / polygon with a discriminator on "type". Without it, a
    # "Polygon" with a point's coordinates would pass as a point.
    point = {"type": "Point", "coordinates": [4.7045, 50.5638]}
    assert brapi_openapi.errors("geoJSON", {"type": "Feature", "geometry": point}) == []
    errors = brapi_openapi.errors("geoJSON", {"geometry": point | {"type": "Polygon"}})
    assert errors == [
        "$.geometry.coordinates[0]: 4.7045 is not of type 'array'",
        "$.geometry.coordinates[1]: 50.5638 is not of type 'array'",
    ]


# --- where the families disagree: what a document passing both must (not) hold ------------


def test_observation_unit_position_object_or_list(brapi_openapi, brapi_datamodel):
    # The wire format has ONE position object, the data model a LIST of them (one-to-many):
    # no document with observationUnitPosition passes both.
    position = {
        "observationLevel": {"levelName": "plot", "levelOrder": 2, "levelCode": "101"},
        "observationLevelRelationships": [
            {"levelName": "field", "levelOrder": 0, "levelCode": "GBX-F7"},
            {"levelName": "rep", "levelOrder": 1, "levelCode": "2"},
        ],
        "entryType": "TEST",
        "positionCoordinateX": "3",
        "positionCoordinateXType": "GRID_COL",
        "positionCoordinateY": "12",
        "positionCoordinateYType": "GRID_ROW",
    }
    wire = OBSERVATION_UNIT | {"observationUnitPosition": position}
    model = OBSERVATION_UNIT | {"observationUnitPosition": [position]}
    assert brapi_openapi.errors("ObservationUnit", wire) == []
    assert brapi_datamodel.errors("ObservationUnit", model) == []
    assert brapi_openapi.errors("ObservationUnit", model)[0].startswith(
        "$.observationUnitPosition: [{"
    )
    assert brapi_datamodel.errors("ObservationUnit", wire)[0].endswith(
        "is not of type 'null', 'array'"
    )
    # geoCoordinates inside it: one geoJSON object vs a list of GeoJSON (with geoJSONDbId)
    geo = {"type": "Feature", "geometry": {"type": "Point", "coordinates": [4.7045, 50.5638]}}
    assert brapi_openapi.errors("ObservationUnitPosition", {"geoCoordinates": geo}) == []
    assert (
        brapi_datamodel.errors(
            "ObservationUnitPosition", {"geoCoordinates": [geo | {"geoJSONDbId": "P101"}]}
        )
        == []
    )


def test_scale_valid_values_object_or_list(brapi_openapi, brapi_datamodel):
    # The wire format's validValues is an object (min/max/categories); the data model's a list
    # whose item $ref (Scale.json#/$defs/ValidValue) resolves to nothing: leave it out.
    limits = {"minimumValue": "0", "maximumValue": "2.5"}
    wire = edited(OBSERVATION_VARIABLE, "scale.validValues", limits)
    assert brapi_openapi.errors("ObservationVariable", wire) == []
    assert brapi_datamodel.errors("ObservationVariable", wire) == [
        f"$.scale.validValues: {limits!r} is not of type 'null', 'array'"
    ]
    model = edited(OBSERVATION_VARIABLE, "scale.validValues", [limits])
    assert brapi_datamodel.errors("ObservationVariable", model) == [
        "$.scale.validValues[0]: schema bug: $ref '../BrAPI-Phenotyping/Scale.json#/$defs/"
        "ValidValue' resolves to nothing, no value can be checked"
    ]
    assert (
        brapi_datamodel.errors("ObservationVariable", edited(model, "scale.validValues", [])) == []
    )


def test_ontology_reference_needs_both_shapes(brapi_openapi, brapi_datamodel):
    # Wire: ontologyDbId + ontologyName required; data model: an `ontology` object (itself
    # requiring ontologyDbId + ontologyName). A reference passing both holds the two.
    ontology = {"ontologyDbId": "CO_321", "ontologyName": "Crop Ontology wheat trait dictionary"}
    wire = edited(OBSERVATION_VARIABLE, "ontologyReference", ontology | {"version": "v2023-08-16"})
    assert brapi_openapi.errors("ObservationVariable", wire) == []
    assert brapi_datamodel.errors("ObservationVariable", wire) == [
        "$.ontologyReference: 'ontology' is a required property"
    ]
    both = edited(wire, "ontologyReference.ontology", ontology)
    assert brapi_openapi.errors("ObservationVariable", both) == []
    assert brapi_datamodel.errors("ObservationVariable", both) == []


def test_data_model_only_requirements(brapi_openapi, brapi_datamodel):
    # Nested objects of the data model carry their own DbId, required where the wire has none.
    cases = [
        ("ObservationUnit", "treatments.0.treatmentDbId", "$.treatments[0]: 'treatmentDbId'"),
        ("Image", "imageLocation.geoJSONDbId", "$.imageLocation: 'geoJSONDbId'"),
    ]
    for entity, path, message in cases:
        doc = edited(DOCUMENTS[entity], path)
        assert brapi_openapi.errors(entity, doc) == []
        assert brapi_datamodel.errors(entity, doc) == [f"{message} is a required property"]
    levels = [{"levelName": "plot", "levelOrder": 2}]
    assert brapi_openapi.errors("Study", STUDY | {"observationLevels": levels}) == []
    assert brapi_datamodel.errors("Study", STUDY | {"observationLevels": levels}) == [
        "$.observationLevels[0]: 'observationLevelsDbId' is a required property"
    ]


def test_relationships_are_nested_objects_in_the_data_model(brapi_openapi, brapi_datamodel):
    # The data model links entities as nested objects (relationshipType many-to-one: the
    # whole related entity, with its required fields); the wire format by flat ...DbId fields.
    # Neither forbids extra fields, so the flat ids pass the data model as unknown fields.
    nested = OBSERVATION | {"observationUnit": {"observationUnitDbId": "GBX23-WW-N-P101"}}
    assert brapi_datamodel.errors("Observation", nested) == []
    flat_object = OBSERVATION | {"observationUnit": "GBX23-WW-N-P101"}
    assert brapi_openapi.errors("Observation", flat_object) == []
    assert brapi_datamodel.errors("Observation", flat_object) == [
        "$.observationUnit: 'GBX23-WW-N-P101' is not of type 'object'"
    ]
    incomplete = OBSERVATION | {"observationVariable": {"observationVariableName": "PH_M_m"}}
    assert len(brapi_datamodel.errors("Observation", incomplete)) == 4  # DbId, trait, method, scale


def test_unknown_fields_pass(brapi):
    # No schema of either family sets additionalProperties: false: misspelt fields pass.
    assert brapi.errors("Observation", OBSERVATION | {"obsevationTimeStamp": 3}) == []
