"""Reading the campaign's CSV tables (manifest, plots, weather, references)."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from datetime import datetime
from pathlib import Path

import pandas as pd

#: Columns every ``captures.csv`` must have (besides one column per sensor).
CAPTURE_COLUMNS = ("capture_id", "plot_id", "time", "kind")
#: Optional manifest columns known to phenofuse.
CAPTURE_OPTIONAL = ("ils",)
PLOT_COLUMNS = ("plot_id", "trial", "block", "treatment")
PLOT_OPTIONAL = ("sowing_date", "variety")
#: Weather values the CWSI averages over the minutes before a capture (traits.thermal).
WEATHER_CWSI_COLUMNS = (
    "air_temperature_c",
    "relative_humidity_pct",
    "wind_speed_m_s",
    "sw_direct_w_m2",
    "sw_diffuse_w_m2",
)
WEATHER_COLUMNS = ("time", *WEATHER_CWSI_COLUMNS, "precipitation_mm")
REFERENCE_COLUMNS = ("plot_id", "date", "variable", "value", "unit")


#: Per-sensor manifest columns: exposure time (s) and sensor gain (dimensionless, default 1).
EXPOSURE_PREFIX = "exposure_"
GAIN_PREFIX = "gain_"
#: Gain of a sensor whose ``gain_<sensor>`` cell is absent or empty.
DEFAULT_GAIN = 1.0


def manifest_columns(sensors: Sequence[str], gains: bool = False) -> list[str]:
    """The columns of a ``captures.csv`` in their usual order.

    :data:`CAPTURE_COLUMNS`, one image column per sensor, one ``exposure_<sensor>`` column per
    sensor, with ``gains`` one ``gain_<sensor>`` column per sensor, then
    :data:`CAPTURE_OPTIONAL`.
    """
    return [
        *CAPTURE_COLUMNS,
        *sensors,
        *[f"{EXPOSURE_PREFIX}{s}" for s in sensors],
        *([f"{GAIN_PREFIX}{s}" for s in sensors] if gains else []),
        *CAPTURE_OPTIONAL,
    ]


def parse_gain(value: str) -> float:
    """Parse a ``gain_<sensor>`` cell: the sensor's analogue gain relative to its
    calibration (dimensionless; MicaSense ``ISO / 100``); ``""`` gives :data:`DEFAULT_GAIN`.

    Raises
    ------
    ValueError
        When the cell is not a finite number > 0 (the message says what was expected).
    """
    if value == "":
        return DEFAULT_GAIN
    try:
        g = float(value)
    except ValueError:
        raise ValueError(f"{value!r} is not a number (sensor gain, 1 = as calibrated)") from None
    if not (g > 0 and g < float("inf")):
        raise ValueError(f"gain {value} must be a finite number > 0 (1 = as calibrated)")
    return g


class TableError(Exception):
    """A CSV table cannot be read at all (message names the file)."""


def read_table(path: str | Path) -> pd.DataFrame:
    """Read a CSV file as strings (no type guessing, empty cells as ``""``).

    Column names and cells are stripped of surrounding white space.

    Raises
    ------
    TableError
        When the file is missing, empty or not parseable as CSV, or a row has more cells
        than the header has columns (pandas would silently take the first cells for an
        index and shift every other cell one column to the left).
    """
    path = Path(path)
    if not path.is_file():
        raise TableError(f"{path}: file not found")
    try:
        with warnings.catch_warnings():
            # index_col=False: extra cells raise this warning instead of making an index
            warnings.simplefilter("error", pd.errors.ParserWarning)
            df = pd.read_csv(
                path, dtype=str, keep_default_na=False, skipinitialspace=True, index_col=False
            )
    except pd.errors.EmptyDataError as exc:
        raise TableError(f"{path}: the file is empty (expected a header line)") from exc
    except pd.errors.ParserWarning as exc:
        raise TableError(
            f"{path}: the first data row has more cells than the header has columns; quote "
            "cells that hold a comma, or name every column in the header"
        ) from exc
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise TableError(f"{path}: not a valid CSV file ({exc})") from exc
    df.columns = [str(c).strip() for c in df.columns]
    return df.apply(lambda col: col.str.strip())


def parse_time(value: str) -> datetime:
    """Parse an ISO 8601 time that carries a UTC offset.

    Raises
    ------
    ValueError
        With the expected format, when the value is empty, malformed or has no offset.
    """
    if not value:
        raise ValueError(
            "empty time (expected ISO 8601 with offset, e.g. 2021-05-04T11:32:00+02:00)"
        )
    try:
        t = datetime.fromisoformat(value.replace("Z", "+00:00"))
    except ValueError as exc:
        raise ValueError(
            f"{value!r} is not an ISO 8601 time (expected e.g. 2021-05-04T11:32:00+02:00)"
        ) from exc
    if t.tzinfo is None or t.utcoffset() is None:
        raise ValueError(f"{value!r} has no UTC offset (write e.g. {value}+02:00)")
    return t


def parse_float(value: str) -> float | None:
    """Parse a number cell; ``""`` gives ``None``; raises ValueError otherwise."""
    if value == "":
        return None
    return float(value)


def line_of(index: int) -> int:
    """File line number of a data row (header is line 1)."""
    return int(index) + 2
