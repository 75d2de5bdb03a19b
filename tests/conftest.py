"""Shared test fixtures, and the one place that finds the real public test data.

The data sets listed in ``tests/data/registry.toml`` live in ``$PHENOFUSE_TEST_DATA`` when
that variable is set, else in ``../shared/data`` beside the clone (CI lays them there). A
test that needs them asks for the ``shared_data`` fixture (directly or through another
fixture). Without the data, each such test fails with :data:`MISSING_DATA_MESSAGE` and sets
up none of its fixtures; every other test runs as usual.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: Environment variable naming the test-data folder; when set, it replaces the default.
DATA_ENV = "PHENOFUSE_TEST_DATA"
#: ``../shared/data`` beside the clone (CI lays it there too).
SHARED_DATA = REPO.parent / "shared" / "data"
#: The data files the tests read: per data set, its source, licence and files (path relative
#: to the data folder, size, SHA-256). tests/test_data_registry.py checks the copy against it.
REGISTRY_FILE = Path(__file__).parent / "data" / "registry.toml"
REGISTRY: dict[str, dict] = tomllib.loads(REGISTRY_FILE.read_text(encoding="utf-8"))["datasets"]


def resolve_test_data() -> tuple[Path | None, str]:
    """Find the test-data folder: ``$PHENOFUSE_TEST_DATA`` if set (no fall-back), else
    ``../shared/data`` beside the clone.

    Returns
    -------
    (Path or None, str)
        The folder, or None when it is missing or lacks a data set of the registry (an
        empty folder counts as not found); and a line saying where it was looked for.
    """
    env = os.environ.get(DATA_ENV, "")
    root = Path(env).expanduser() if env else SHARED_DATA
    where = f"{DATA_ENV}={env}" if env else f"{root} ({DATA_ENV} unset)"
    if not root.is_dir():
        return None, f"{where}: no such folder"
    lacking = sorted(name for name in REGISTRY if not (root / name).is_dir())
    if len(lacking) == len(REGISTRY):
        return None, f"{where}: holds none of the data sets"
    if lacking:
        return None, f"{where}: lacks {', '.join(f'{n}/' for n in lacking)}"
    return root, where


TEST_DATA, TEST_DATA_WHERE = resolve_test_data()
MISSING_DATA_MESSAGE = (
    f"test data not found: {TEST_DATA_WHERE}. Put the data sets of tests/data/registry.toml "
    f"({', '.join(f'{n}/' for n in sorted(REGISTRY))}) in ../shared/data beside the clone "
    f"({SHARED_DATA}), or set {DATA_ENV} to the folder that holds them."
)


def pytest_report_header(config):
    return f"test data: {TEST_DATA_WHERE}" + ("" if TEST_DATA else " -> NOT FOUND")


class MissingTestData(pytest.Item):
    """Stands in for a test that needs the shared data when they are not found: it fails
    with :data:`MISSING_DATA_MESSAGE` and sets up none of the test's fixtures (a fixture that
    failed would make the test an error, and a module fixture would fail once per test)."""

    def __init__(self, *, original: pytest.Item, **kwargs):
        super().__init__(**kwargs)
        self.original = original
        self.own_markers.extend(original.own_markers)
        self.keywords.update(original.keywords)

    def runtest(self):
        pytest.fail(MISSING_DATA_MESSAGE, pytrace=False)

    def reportinfo(self):
        return self.original.reportinfo()


@pytest.hookimpl(trylast=True)  # after -m / -k deselection
def pytest_collection_modifyitems(session, config, items):
    if TEST_DATA is not None:
        return
    for i, item in enumerate(items):
        if "shared_data" in getattr(item, "fixturenames", ()):
            items[i] = MissingTestData.from_parent(item.parent, name=item.name, original=item)


def pytest_generate_tests(metafunc):
    if "registered_file" in metafunc.fixturenames:
        files = [f for ds in REGISTRY.values() for f in ds["files"]]
        metafunc.parametrize("registered_file", files, ids=[f["path"] for f in files])


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Folder of the real public data sets (read only), found by :func:`resolve_test_data`."""
    if TEST_DATA is None:  # only reached through request.getfixturevalue
        pytest.fail(MISSING_DATA_MESSAGE, pytrace=False)
    return TEST_DATA


@pytest.fixture(scope="session")
def data_registry() -> dict[str, dict]:
    """``tests/data/registry.toml``: data-set name -> source, licence, used_by, files."""
    return REGISTRY


@pytest.fixture(scope="session")
def data_resolver():
    """:func:`resolve_test_data` (for its own tests)."""
    return resolve_test_data


#: The simulated ``seasons`` fixture (benchmarks/seasons.py --write-fixture).
SEASONS = Path(__file__).parent / "agronomy" / "data" / "seasons"


@pytest.fixture(scope="session")
def seasons_analysis():
    """``(about, inputs, AnalysisResult)`` of the simulated seasons fixture, analysed once per
    session (~30 s; tests/agronomy/test_seasons_models.py and tests/export use it).

    ``inputs`` holds the tables given to :func:`phenofuse.agronomy.campaign.analyse_tables`
    (``traits``, ``captures``, ``plots``, ``weather``, ``references``)."""
    import json

    import pandas as pd

    from phenofuse.agronomy.campaign import analyse_tables
    from phenofuse.agronomy.references import parse_references

    about = json.loads((SEASONS / "about.json").read_text())
    plots = pd.read_csv(SEASONS / "plots.csv", dtype=str, keep_default_na=False)
    weather = pd.read_parquet(SEASONS / "weather.parquet")
    weather["time"] = weather["time"].astype(str)
    refs_csv = pd.read_csv(SEASONS / "references.csv", dtype=str, keep_default_na=False)
    inputs = {
        "traits": pd.read_parquet(SEASONS / "traits.parquet"),
        "captures": pd.read_parquet(SEASONS / "captures.parquet"),
        "plots": plots,
        "weather": weather.astype(str).replace({"nan": "", "None": ""}),
        "references": parse_references(refs_csv, "references.csv", plots["plot_id"]),
    }
    result = analyse_tables(
        inputs["traits"],
        inputs["captures"],
        plots,
        latitude=about["latitude"],
        timezone=about["timezone"],
        weather=inputs["weather"],
        references=inputs["references"],
    )
    return about, inputs, result


#: Panel reflectance of the MicaSense RedEdge sample (upstream's values, per band nm).
MICASENSE_PANEL = "475=0.67,560=0.69,668=0.68,840=0.61,717=0.67"


@pytest.fixture(scope="session")
def micasense_imported(shared_data, tmp_path_factory) -> tuple[Path, str]:
    """``phenofuse import micasense`` of the real RedEdge sample: (campaign folder, printed
    report). Shared by tests/test_import_micasense.py and tests/export (read-only use)."""
    from typer.testing import CliRunner

    from phenofuse.cli import app

    out = tmp_path_factory.mktemp("import") / "rededge"
    source = shared_data / "micasense_rededge_2017"
    result = CliRunner().invoke(
        app, ["import", "micasense", str(source), "--out", str(out),
              "--panel-reflectance", MICASENSE_PANEL],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    return out, result.output


def run_ddtm_only(out: Path) -> Path:
    """Run an imported campaign, registration restricted to the DDTM (``real-time``): the
    slave pixels then sit where the rig's plane homography puts them."""
    import tomli_w

    from phenofuse.pipeline.runner import run_campaign

    path = out / "campaign.toml"
    doc = tomllib.loads(path.read_text())
    doc["registration"]["strategy"] = "real-time"
    path.write_text(tomli_w.dumps(doc))
    summary = run_campaign(path, workers=1, progress=False, report=False)
    assert summary.status_counts.get("ok") == 2, summary.status_counts
    return out


@pytest.fixture(scope="session")
def ddtm_runner():
    """:func:`run_ddtm_only`, for tests that run other imports the same way."""
    return run_ddtm_only


@pytest.fixture(scope="session")
def micasense_ran(micasense_imported) -> Path:
    """The imported RedEdge campaign (dls_ils = "auto": BRF from the panel capture), run once
    per session with the DDTM registration."""
    return run_ddtm_only(micasense_imported[0])


def doc_commands(page: str, heading: str) -> list[list[str]]:
    """The ``phenofuse ...`` commands of the bash blocks in one section of a docs page.

    Parameters
    ----------
    page
        Path below ``docs/``, e.g. ``"own-rig.md"``.
    heading
        The section's ``## `` heading text; its blocks up to the next ``## `` heading count.

    Returns
    -------
    list of list of str
        Each command's arguments after ``phenofuse`` (shell-split, ``\\`` continuations
        joined, ``#`` comments dropped), in the page's order.
    """
    import re
    import shlex

    text = (REPO / "docs" / page).read_text(encoding="utf-8")
    start = text.index(f"## {heading}\n")
    end = text.find("\n## ", start + 3)
    section = text[start : end if end > 0 else None]
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", section, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words and words[0] == "phenofuse":
                commands.append(words[1:])
    return commands
