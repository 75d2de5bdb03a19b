"""Input fuzzing: corrupt campaign inputs never give a traceback, and what is reported names
the file (issue #17).

Hypothesis corrupts one input of a small valid campaign at a time -- ``campaign.toml``,
``rig.toml``, ``captures.csv``, ``weather.csv``, the ILS record and a TIFF image -- and checks
the entry points: :func:`phenofuse.validate.validate_campaign` (and ``phenofuse validate``)
never raises and every problem names its file; the readers the run uses
(:func:`phenofuse.io.images.read_image`, :func:`phenofuse.io.spectra.read_ils_spectrum`,
:func:`phenofuse.io.tables.read_table`) raise only their documented error, naming the file.

The campaign is written once per module and every example restores the file it corrupted.
The searches are derandomised (the same examples on every run, no example database) and each
bug they found is kept as an ``@example``.
"""

from __future__ import annotations

import csv
import io
import math
import tomllib
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import cv2
import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from phenofuse.cli import app
from phenofuse.examples import RIG, tiny_campaign
from phenofuse.io.images import InputError, read_image
from phenofuse.io.spectra import SpectrumError, read_ils_spectrum
from phenofuse.io.tables import CAPTURE_COLUMNS, WEATHER_COLUMNS, TableError, read_table
from phenofuse.validate import ValidationReport, validate_campaign

FUZZ = settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    derandomize=True,
    database=None,
)

IMAGE = "images/C001_ms800.tif"
#: A file name longer than file systems allow (Path.exists raises for it).
LONG = "x" * 300
ILS = "images/ils.csv"
WEATHER = (
    "time,air_temperature_c,relative_humidity_pct,wind_speed_m_s,sw_direct_w_m2,"
    "sw_diffuse_w_m2,precipitation_mm\n"
    "2021-05-04T13:10:00+02:00,18.5,61,2.0,610,120,0\n"
    "2021-05-04T13:15:00+02:00,18.7,60,2.2,615,118,0\n"
    "2021-05-04T13:20:00+02:00,18.9,59,1.9,620,121,0\n"
    "2021-05-04T13:25:00+02:00,19.0,58,2.1,618,119,0.2\n"
)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Path:
    """A valid two-capture campaign with a weather table (``campaign.toml``)."""
    toml = tiny_campaign(tmp_path_factory.mktemp("fuzz") / "c", n_captures=2, n_plots=1)
    (toml.parent / "weather.csv").write_text(WEATHER)
    text = toml.read_text()
    toml.write_text(
        text.replace('output = "results"', 'output = "results"\nweather = "weather.csv"')
    )
    report = validate_campaign(toml)
    assert report.ok, [str(p) for p in report.errors]
    return toml


@contextmanager
def _swapped(path: Path, data: bytes) -> Iterator[Path]:
    """``path`` holds ``data`` inside the block, its own bytes again after it."""
    original = path.read_bytes()
    path.write_bytes(data)
    try:
        yield path
    finally:
        path.write_bytes(original)


def _names(problem, file: Path) -> bool:
    return Path(problem.file).name == file.name or file.name in problem.message


def _validated(toml: Path, bad: Path | None = None, severity: str = "error") -> ValidationReport:
    """The property: no exception, every problem names a file, and when ``bad`` is given
    (an input that cannot be used) a problem of ``severity`` names it."""
    report = validate_campaign(toml)
    for p in report.problems:
        assert p.severity in ("error", "warning", "info"), p
        assert p.file and p.message, p
        if p.where.startswith("line "):
            assert p.file.endswith(".csv"), p
    if bad is not None:
        hits = [p for p in report.problems if p.severity == severity and _names(p, bad)]
        assert hits, f"no {severity} names {bad.name}:\n" + "\n".join(map(str, report.problems))
    return report


# --------------------------------------------------------------------------------------
# Strategies
# --------------------------------------------------------------------------------------

_TEXT = st.text(max_size=16)
_ODD_STRINGS = st.sampled_from(
    [
        "",
        " ",
        LONG,
        "a\x00b",
        "~nouser/x",
        "nan",
        "-1",
        "images",
        "/nonexistent/x.toml",
        "Mars/Olympus",
    ]
)
_SCALARS = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.sampled_from([0, -1, -1e308, 1e308, math.nan, math.inf, -math.inf, 1e-320]),
    st.floats(),
    _TEXT,
    _ODD_STRINGS,
    st.dates(),
)
_VALUES = st.recursive(
    _SCALARS,
    lambda v: st.lists(v, max_size=4) | st.dictionaries(_TEXT, v, max_size=3),
    max_leaves=6,
)


def _keys(table: dict, prefix: tuple = ()) -> list[tuple]:
    out = []
    for k, v in table.items():
        out.append(prefix + (k,))
        if isinstance(v, dict):
            out.extend(_keys(v, prefix + (k,)))
    return out


CAMPAIGN_KEYS = [
    ("campaign",),
    ("campaign", "name"),
    ("site",),
    *[("site", k) for k in ("latitude", "longitude", "elevation_m", "timezone")],
    ("paths",),
    *[("paths", k) for k in ("rig", "captures", "plots", "output", "weather", "panel")],
    ("paths", "references"),
    ("stereo", "num_disparities"),
    ("processing", "workers"),
    ("traits", "indices"),
    ("traits", "bands"),
    ("traits", "bands", "red"),
    ("organs", "nir_band_nm"),
    ("organs", "band_tolerance_nm"),
    ("plant",),
    ("qc",),
    ("study", "factors"),
    ("study", "events"),
    ("unknown_table", "key"),
]
RIG_KEYS = [
    *_keys(RIG),
    ("ils", "range_nm"),
    ("rgb",),
    ("ddtm",),
    ("response",),
    ("cameras", "ms800", "filter_curve"),
    ("cameras", "ms800", "flat_field"),
    ("cameras", "ms800", "black_level"),
    ("cameras", "ms800", "saturation_dn"),
    ("cameras", "ms800", "vignetting_polynomial"),
    ("cameras", "ms800", "vignetting_center_px"),
    ("cameras", "rgb_left", "channel_gains"),
    ("cameras", "thermal"),
    ("cameras", "Bad Name"),
]


def _toml_edits(keys: list[tuple]):
    """Lists of ``("set", key, value)`` / ``("del", key)`` edits of a TOML table."""
    key = st.sampled_from(keys)
    edit = st.one_of(
        st.tuples(st.just("set"), key, _VALUES),
        st.tuples(st.just("del"), key),
    )
    return st.lists(edit, min_size=1, max_size=3)


def _edited_toml(data: dict, edits: list[tuple]) -> bytes:
    for op, key, *value in edits:
        node = data
        for k in key[:-1]:
            if not isinstance(node.get(k), dict):
                node[k] = {}
            node = node[k]
        if op == "del":
            node.pop(key[-1], None)
        else:
            node[key[-1]] = value[0]
    return tomli_w.dumps(data).encode()


def _damaged(original: bytes, damage: tuple) -> bytes:
    """Bytes damaged as ``damage`` says: ``("bytes", data)`` (instead of the file),
    ``("truncate", n)``, ``("latin1", n)`` (a non-UTF-8 byte at n), ``("bom",)``,
    ``("crlf",)``, ``("delimiter", d)``."""
    op, *args = damage
    if op == "bytes":
        return args[0]
    if op == "truncate":
        return original[: args[0] % (len(original) + 1)]
    if op == "latin1":
        n = args[0] % (len(original) + 1)
        return original[:n] + b"\xe9" + original[n:]
    if op == "bom":
        return b"\xef\xbb\xbf" + original
    if op == "crlf":
        return original.replace(b"\n", b"\r\n")
    if op == "delimiter":
        return original.replace(b",", args[0])
    raise AssertionError(op)


_DAMAGE = st.one_of(
    st.tuples(st.just("bytes"), st.binary(max_size=300)),
    st.tuples(st.just("truncate"), st.integers(0, 10_000)),
    st.tuples(st.just("latin1"), st.integers(0, 10_000)),
    st.tuples(st.just("bom")),
    st.tuples(st.just("crlf")),
    st.tuples(st.just("delimiter"), st.sampled_from([b";", b"\t", b"|", b" "])),
)


def _parses(data: bytes) -> dict | None:
    try:
        return tomllib.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None


def _utf8(data: bytes) -> bool:
    try:
        data.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return True


# Cells of a CSV table: text, numbers, times, paths and the usual mistakes.
_NUMBER_CELLS = st.one_of(
    st.floats().map(repr),
    st.integers(-(10**20), 10**20).map(str),
    st.sampled_from(["", "nan", "inf", "-inf", "1e400", "25 °C", "1,5", "0x10", "--", "N/A"]),
)
_TIME_CELLS = st.one_of(
    st.datetimes().map(lambda t: t.isoformat()),
    st.sampled_from(
        [
            "",
            "2021-05-04T13:20:00",
            "2021-05-04 13:20",
            "2021-13-45T99:00:00+02:00",
            "04/05/2021 13:20",
            "2021-05-04T13:20:00Z",
            "2021-05-04T13:20:00+25:00",
            "1621000000",
        ]
    ),
)
_PATH_CELLS = st.sampled_from(
    ["", "images", "images/nope.tif", "/", LONG, "images/ils.csv", "a\x00b.tif", "~nouser/x.tif"]
)
_CELLS = st.one_of(_TEXT, _NUMBER_CELLS, _TIME_CELLS, _PATH_CELLS)


def _row_edits(columns: tuple[str, ...], rows: int):
    """Lists of edits of a CSV's rows (the header is only ever shortened)."""
    r = st.integers(1, rows)
    return st.lists(
        st.one_of(
            st.tuples(st.just("cell"), r, st.integers(0, 20), _CELLS),
            st.tuples(st.just("drop"), st.sampled_from(columns)),
            st.tuples(st.just("extra"), r, _CELLS),
            st.tuples(st.just("short"), r, st.integers(0, 5)),
            st.tuples(st.just("insert"), r, st.lists(st.sampled_from(["", " ", ","]), max_size=3)),
            st.tuples(st.just("duplicate"), r),
        ),
        min_size=1,
        max_size=4,
    )


def _edited_csv(original: str, edits: list[tuple]) -> bytes:
    rows = list(csv.reader(io.StringIO(original)))
    for op, *args in edits:
        n = len(rows) - 1
        r = 1 + (args[0] - 1) % n if op != "drop" and n > 0 else 0
        if op == "cell" and r and rows[r]:
            rows[r][args[1] % len(rows[r])] = args[2]
        elif op == "drop" and args[0] in rows[0]:
            i = rows[0].index(args[0])
            rows = [row[:i] + row[i + 1 :] for row in rows]
        elif op == "extra" and r:
            rows[r].append(args[1])
        elif op == "short" and r:
            rows[r] = rows[r][: args[1]]
        elif op == "insert":
            rows.insert(max(r, 1), list(args[1]))
        elif op == "duplicate" and n > 1:
            first = rows[1 if r != 1 else 2]
            if rows[r] and first:
                rows[r][0] = first[0]
    out = io.StringIO()
    csv.writer(out, lineterminator="\n").writerows(rows)
    return out.getvalue().encode()


def _lacks(data: bytes, required: tuple[str, ...]) -> bool:
    """True when the file is unusable as a table with those columns: not UTF-8, empty, or a
    required column missing from its header."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return True
    if not text.strip():
        return True
    header = [h.strip() for h in next(csv.reader(io.StringIO(text)), [])]
    return any(c not in header for c in required)


# --------------------------------------------------------------------------------------
# campaign.toml and rig.toml
# --------------------------------------------------------------------------------------


@FUZZ
@given(damage=_DAMAGE)
def test_damaged_campaign_toml_is_reported(campaign, damage):
    data = _damaged(campaign.read_bytes(), damage)
    parsed = _parses(data)
    unusable = parsed is None or not {"campaign", "site"} <= set(parsed)
    with _swapped(campaign, data):
        _validated(campaign, campaign if unusable else None)


@FUZZ
@given(edits=_toml_edits(CAMPAIGN_KEYS))
@example(edits=[("set", ("site", "timezone"), LONG)])  # OSError out of ZoneInfo
@example(edits=[("set", ("paths", "rig"), LONG)])  # OSError out of Path.exists
@example(edits=[("set", ("paths", "captures"), "a\x00b")])  # ValueError out of Path.resolve
def test_wrong_values_in_campaign_toml_are_reported(campaign, edits):
    data = _edited_toml(tomllib.loads(campaign.read_text()), edits)
    with _swapped(campaign, data):
        _validated(campaign)


@FUZZ
@given(damage=_DAMAGE)
def test_damaged_rig_toml_is_reported(campaign, damage):
    rig = campaign.parent / "rig.toml"
    data = _damaged(rig.read_bytes(), damage)
    with _swapped(rig, data):
        _validated(campaign, rig if _parses(data) is None else None)


@FUZZ
@given(edits=_toml_edits(RIG_KEYS))
@example(edits=[("set", ("ddtm",), LONG)])  # OSError out of Path.is_file
@example(edits=[("set", ("cameras", "ms800", "filter_curve"), "a\x00b")])  # ValueError: open
def test_wrong_values_in_rig_toml_are_reported(campaign, edits):
    rig = campaign.parent / "rig.toml"
    data = _edited_toml(tomllib.loads(rig.read_text()), edits)
    with _swapped(rig, data):
        _validated(campaign)


# --------------------------------------------------------------------------------------
# captures.csv and weather.csv
# --------------------------------------------------------------------------------------


@FUZZ
@given(edits=_row_edits(CAPTURE_COLUMNS + ("ms800", "exposure_ms800", "ils"), 2))
@example(edits=[("extra", 1, "")])  # pandas took capture_id for an index: int("C001") failed
@example(edits=[("cell", 1, 4, LONG)])  # ms800 image: OSError out of Path.is_file
@example(edits=[("cell", 2, 10, LONG)])  # ILS record: OSError out of Path.is_file
@example(edits=[("cell", 1, 5, "~nouser/x.tif")])  # RuntimeError out of Path.expanduser
def test_edited_captures_csv_is_reported(campaign, edits):
    captures = campaign.parent / "captures.csv"
    data = _edited_csv(captures.read_text(), edits)
    with _swapped(captures, data):
        _validated(campaign, captures if _lacks(data, CAPTURE_COLUMNS) else None)
        try:
            read_table(captures)
        except TableError as exc:
            assert "captures.csv" in str(exc)


@FUZZ
@given(damage=_DAMAGE)
def test_damaged_captures_csv_is_reported(campaign, damage):
    captures = campaign.parent / "captures.csv"
    data = _damaged(captures.read_bytes(), damage)
    with _swapped(captures, data):
        _validated(campaign, captures if _lacks(data, CAPTURE_COLUMNS) else None)


@FUZZ
@given(edits=_row_edits(WEATHER_COLUMNS, 4))
def test_edited_weather_csv_is_reported(campaign, edits):
    weather = campaign.parent / "weather.csv"
    data = _edited_csv(weather.read_text(), edits)
    with _swapped(weather, data):
        _validated(campaign, weather if _lacks(data, WEATHER_COLUMNS) else None)


@FUZZ
@given(damage=_DAMAGE)
def test_damaged_weather_csv_is_reported(campaign, damage):
    weather = campaign.parent / "weather.csv"
    data = _damaged(weather.read_bytes(), damage)
    with _swapped(weather, data):
        _validated(campaign, weather if _lacks(data, WEATHER_COLUMNS) else None)


# --------------------------------------------------------------------------------------
# ILS records
# --------------------------------------------------------------------------------------


def _ils_checked(campaign: Path, ils: Path) -> None:
    """read_ils_spectrum raises SpectrumError naming the file, or nothing; validate names the
    record in a problem when it is unreadable."""
    try:
        read_ils_spectrum(ils)
    except SpectrumError as exc:
        assert ils.name in str(exc)
        _validated(campaign, ils, severity="warning")
    else:
        _validated(campaign)


@FUZZ
@given(
    edits=_row_edits(("wavelength_nm", "irradiance_w_m2_nm"), 20)
    | st.lists(st.tuples(st.just("cell"), st.integers(1, 651), st.integers(0, 1), _NUMBER_CELLS))
)
def test_edited_ils_record_is_reported(campaign, edits):
    ils = campaign.parent / ILS
    data = _edited_csv(ils.read_text(), edits)
    with _swapped(ils, data):
        _ils_checked(campaign, ils)


@FUZZ
@given(damage=_DAMAGE)
@example(damage=("bytes", b"\x80"))  # UnicodeDecodeError out of read_ils_spectrum
def test_damaged_ils_record_is_reported(campaign, damage):
    ils = campaign.parent / ILS
    data = _damaged(ils.read_bytes(), damage)
    with _swapped(ils, data):
        _ils_checked(campaign, ils)


# --------------------------------------------------------------------------------------
# TIFF images
# --------------------------------------------------------------------------------------


def _image_checked(campaign: Path, image: Path) -> None:
    """read_image raises InputError naming the file, or gives an array; validate names the
    image in an error when the run could not read it."""
    try:
        read_image(image, "ms800")
    except InputError as exc:
        assert image.name in exc.message and exc.reason.endswith(":ms800")
        _validated(campaign, image)
    else:
        _validated(campaign)


@FUZZ
@given(
    flips=st.lists(
        st.tuples(st.integers(0, 511), st.integers(1, 255)), min_size=1, max_size=8, unique=True
    )
)
@example(flips=[(256, 1)])  # zlib data damaged: validate said nothing, the run failed it
@example(flips=[(4, 1)])  # no page: a shape () made the size check raise IndexError
@example(flips=[(43, 1)])  # shape (0, 128, 160) of pixels: validate said nothing
def test_tiff_with_flipped_header_bytes_is_reported(campaign, flips):
    image = campaign.parent / IMAGE
    data = bytearray(image.read_bytes())
    for offset, mask in flips:
        data[offset % min(512, len(data))] ^= mask
    with _swapped(image, bytes(data)):
        _image_checked(campaign, image)


def _encoded(ext: str, shape: tuple[int, ...], dtype) -> bytes:
    ok, buf = cv2.imencode(ext, np.full(shape, 100, dtype))
    assert ok
    return buf.tobytes()


@FUZZ
@given(
    cut=st.integers(0, 10_000),
    other=st.sampled_from(["none", "empty", "png", "png16", "jpeg", "jpeg_rgb", "gif", "text"]),
)
def test_truncated_or_other_format_tiff_is_reported(campaign, cut, other):
    image = campaign.parent / IMAGE
    data = image.read_bytes()
    if other == "empty":
        data = b""
    elif other == "png":
        data = _encoded(".png", (128, 160), np.uint8)
    elif other == "png16":
        data = _encoded(".png", (128, 160), np.uint16)
    elif other == "jpeg":
        data = _encoded(".jpg", (128, 160), np.uint8)
    elif other == "jpeg_rgb":
        data = _encoded(".jpg", (40, 30, 3), np.uint8)
    elif other == "gif":
        data = b"GIF89a\x01\x00\x01\x00\x00\x00\x00;"
    elif other == "text":
        data = b"capture_id,plot_id\n"
    data = data[:cut]  # the TIFF itself is always cut, the others now and then
    with _swapped(image, data):
        _image_checked(campaign, image)


# --------------------------------------------------------------------------------------
# phenofuse validate
# --------------------------------------------------------------------------------------


def _cli(campaign: Path, file: Path, unusable: bool) -> None:
    res = CliRunner().invoke(app, ["validate", str(campaign)])
    assert res.exception is None or isinstance(res.exception, SystemExit), res.output
    assert res.exit_code in (0, 2), res.output
    if unusable:
        assert res.exit_code == 2
        assert file.name in "".join(res.output.split())  # the console wraps long lines


@settings(FUZZ, max_examples=10)
@given(damage=_DAMAGE)
def test_cli_validate_names_a_damaged_campaign_toml(campaign, damage):
    data = _damaged(campaign.read_bytes(), damage)
    parsed = _parses(data)
    with _swapped(campaign, data):
        _cli(campaign, campaign, parsed is None or not {"campaign", "site"} <= set(parsed))


@settings(FUZZ, max_examples=10)
@given(damage=_DAMAGE)
def test_cli_validate_names_a_damaged_captures_csv(campaign, damage):
    captures = campaign.parent / "captures.csv"
    data = _damaged(captures.read_bytes(), damage)
    with _swapped(captures, data):
        _cli(campaign, captures, _lacks(data, CAPTURE_COLUMNS))


def test_helpers_restore_the_campaign(campaign):
    """Every example put its file back: the campaign is still valid."""
    assert validate_campaign(campaign).ok
    assert read_ils_spectrum(campaign.parent / ILS).range_nm == (350.0, 1000.0)
    assert read_image(campaign.parent / IMAGE).shape == (128, 160)
    assert _utf8((campaign.parent / "captures.csv").read_bytes())
