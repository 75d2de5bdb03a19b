"""The command line: run, steps, validate, demo."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import duckdb
import pytest
from typer.testing import CliRunner

from phenofuse.cli import app

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tiny"


@pytest.mark.slow
def test_run_the_committed_example(tmp_path):
    shutil.copytree(EXAMPLE, tmp_path / "tiny", ignore=shutil.ignore_patterns("results"))
    campaign = tmp_path / "tiny" / "campaign.toml"
    runner = CliRunner()
    assert runner.invoke(app, ["validate", str(campaign)]).exit_code == 0
    res = runner.invoke(app, ["run", str(campaign), "-j", "1", "--no-progress"])
    assert res.exit_code == 0, res.output
    assert "6 captures: 6 ok" in res.output
    out = tmp_path / "tiny" / "results"
    for name in ("results.duckdb", "traits.parquet", "traits.csv", "plots.parquet", "run.log"):
        assert (out / name).is_file(), name
    con = duckdb.connect(str(out / "results.duckdb"), read_only=True)
    assert con.execute("SELECT count(*) FROM runs WHERE status = 'finished'").fetchall() == [(1,)]
    n = con.execute("SELECT count(*) FROM traits WHERE trait = 'plant_ratio'").fetchall()
    assert n == [(6,)]
    res = runner.invoke(app, ["run", str(campaign), "--only", "nope"])
    assert res.exit_code == 2 and "unknown step 'nope'" in res.output


def test_steps_and_version():
    runner = CliRunner()
    res = runner.invoke(app, ["steps"])
    assert res.exit_code == 0 and "plant" in res.output
    assert runner.invoke(app, ["version"]).exit_code == 0


def test_invalid_campaign_exit_code(tmp_path):
    bad = tmp_path / "campaign.toml"
    bad.write_text("[campaign]\nname = 1\n")
    res = CliRunner().invoke(app, ["run", str(bad)])
    assert res.exit_code == 2
    assert "campaign.name" in res.output and "site" in res.output


@pytest.mark.slow
def test_console_script_entry_point():
    res = subprocess.run(
        [sys.executable, "-m", "phenofuse.cli", "--help"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0 and "validate" in res.stdout


def test_stage_commands_are_mounted():
    runner = CliRunner()
    res = runner.invoke(app, ["calibrate", "--help"])
    assert res.exit_code == 0
    for command in ("intrinsics", "stereo", "ddtm", "response", "poses", "white-balance"):
        assert command in res.output
    for group, command in (("ears", "detect"), ("ears", "evaluate"), ("import", "micasense")):
        assert command in runner.invoke(app, [group, "--help"]).output
    for command in ("simulate", "report", "run", "validate", "steps"):
        assert command in runner.invoke(app, ["--help"]).output


def _console_script() -> str:
    """The installed ``phenofuse`` console script (beside this interpreter)."""
    script = Path(sys.executable).with_name("phenofuse")
    return str(script) if script.exists() else shutil.which("phenofuse")


def _phenofuse(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [_console_script(), *args], capture_output=True, text=True, check=False, timeout=600
    )


@pytest.mark.slow
def test_run_warns_about_a_typo_and_strict_refuses_it(tmp_path):
    shutil.copytree(EXAMPLE, tmp_path / "tiny", ignore=shutil.ignore_patterns("results"))
    campaign = tmp_path / "tiny" / "campaign.toml"
    campaign.write_text(campaign.read_text() + '\n[ears]\ntilling = "none"\n')
    strict = _phenofuse("run", str(campaign), "-j", "1", "--no-progress", "--strict")
    assert strict.returncode == 2, strict.stderr
    assert "ears.tilling" in strict.stderr and "tiling" in strict.stderr
    assert not (tmp_path / "tiny" / "results" / "results.duckdb").exists()  # nothing ran
    res = _phenofuse("run", str(campaign), "-j", "1", "--no-progress", "--no-report")
    assert res.returncode == 0, res.stderr
    assert "warning" in res.stderr and "ears.tilling" in res.stderr  # the same as validate
    assert not (tmp_path / "tiny" / "results" / "report").exists()  # --no-report
    con = duckdb.connect(str(tmp_path / "tiny" / "results" / "results.duckdb"), read_only=True)
    stored = con.execute("SELECT reason, severity FROM qc WHERE step = 'validate'").fetchall()
    assert any("ears.tilling" in reason and sev == "warning" for reason, sev in stored)


@pytest.mark.slow
def test_run_exits_non_zero_when_a_capture_failed(tmp_path):
    shutil.copytree(EXAMPLE, tmp_path / "tiny", ignore=shutil.ignore_patterns("results"))
    campaign = tmp_path / "tiny" / "campaign.toml"
    images = tmp_path / "tiny" / "images"
    victim = sorted(images.glob("*_ms800.tif"))[0]
    cid = victim.name.split("_")[0]
    for path in images.glob(f"{cid}_*.tif"):
        path.write_bytes(b"not a tiff")  # nothing usable: the capture fails
    res = _phenofuse("run", str(campaign), "-j", "1", "--no-progress", "--no-report")
    assert res.returncode == 1, res.stderr
    assert "1 failed" in res.stderr and "failed or partial" in res.stderr
    # the others are written
    con = duckdb.connect(str(tmp_path / "tiny" / "results" / "results.duckdb"), read_only=True)
    ok = con.execute("SELECT count(*) FROM captures WHERE status = 'ok'").fetchall()
    assert ok == [(5,)]
