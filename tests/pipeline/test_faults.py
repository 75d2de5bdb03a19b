"""Faults (issue #17): a full disk, images rewritten during the run, a kill during the store
flush. Each ends with every good capture processed, every bad one flagged with its reason,
nothing finished lost and a rerun that recomputes nothing finished."""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import signal
import subprocess
import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import duckdb
import numpy as np
import pandas as pd
import pytest

import phenofuse.capture
from phenofuse.examples import tiny_campaign
from phenofuse.io import images
from phenofuse.io.images import read_image, write_tiff
from phenofuse.pipeline.framework import Step, StepContext, StepOutput, TraitValue
from phenofuse.pipeline.runner import RunSummary, run_campaign

#: Captures of the campaigns made here (tiny: each run takes about a second).
IDS = ("C001", "C002", "C003")


def _campaign(root: Path) -> Path:
    """A 3-capture campaign at 64 x 80 px."""
    return tiny_campaign(root, n_captures=len(IDS), n_plots=len(IDS), seed=2, size=(64, 80))


def _copy(campaign: Path, to: Path) -> Path:
    """A copy of a campaign (inputs only) in ``to``; its ``campaign.toml``."""
    shutil.copytree(campaign.parent, to, ignore=shutil.ignore_patterns("results"))
    return to / campaign.name


def _run(campaign: Path, **kwargs) -> RunSummary:
    return run_campaign(campaign, workers=1, progress=False, report=False, **kwargs)


def _traits(out: Path) -> pd.DataFrame:
    """The trait table of the store, sorted."""
    with duckdb.connect(str(out / "results.duckdb"), read_only=True) as con:
        frame = con.execute("SELECT * FROM traits").df()
    keys = ["capture_id", "organ", "trait", "step"]
    return frame.sort_values(keys).reset_index(drop=True)


def _finished(out: Path) -> set[tuple[str, str]]:
    """(capture, step) of every cache marker."""
    return {(p.parent.parent.name, p.stem) for p in out.glob("captures/*/.steps/*.json")}


def _computed(summary: RunSummary) -> dict[str, list[str]]:
    return {r.capture_id: r.computed for r in summary.results}


def _leftovers(out: Path) -> list[Path]:
    """Temporary files of interrupted writes."""
    return sorted(out.rglob(f".*{images.TMP_SUFFIX}"))


def _rasters_without_marker_hold(out: Path) -> None:
    """Every marker names rasters that exist and read back (nothing truncated taken as
    done)."""
    for marker_path in out.glob("captures/*/.steps/*.json"):
        marker = json.loads(marker_path.read_text())
        folder = marker_path.parent.parent
        for name in marker.get("rasters", []):
            assert read_image(folder / f"{name}.tif").size > 0


# ------------------------------------------------------------------ 1. disk full
class FullDisk:
    """Stands in for :func:`phenofuse.io.images._write_file`: writes fail with ENOSPC (half
    of the data reaches the temporary file first, as on a real full disk) for the files of
    the ``captures`` named, or from the write that would pass ``budget`` bytes on (every
    later write fails too)."""

    def __init__(self, real: Callable, captures: tuple[str, ...] = (), budget: int | None = None):
        self.real = real
        self.captures = captures
        self.budget = budget
        self.written: dict[str, int] = {}
        self.failed: list[str] = []

    def __call__(self, tmp: str, data) -> None:
        capture = Path(tmp).parent.name
        parts = Path(tmp).parts
        if "captures" in parts:
            capture = parts[parts.index("captures") + 1]
        total = sum(self.written.values())
        full = capture in self.captures or (
            self.budget is not None and (bool(self.failed) or total + len(data) > self.budget)
        )
        if full:
            self.failed.append(tmp)
            self.real(tmp, bytes(data[: len(data) // 2]))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.written[capture] = self.written.get(capture, 0) + len(data)
        self.real(tmp, data)


DISK_FULL = re.compile(
    r"disk full \(No space left on device\) while writing (?P<file>\S+): free space and rerun"
)


def _check_flagged(summary: RunSummary, bad: set[str]) -> None:
    """The ``bad`` captures failed (or are partial) with one disk-full message naming a file
    of theirs; the others are ok; the exit status says some failed."""
    by_id = {r.capture_id: r for r in summary.results}
    assert set(by_id) == set(IDS)
    assert {i for i, r in by_id.items() if r.status == "ok"} == set(IDS) - bad
    for capture_id in bad:
        rows = [q for q in by_id[capture_id].qc if q["reason"] == "disk_full"]
        assert len(rows) == 1, rows  # one clear message, not one per step
        match = DISK_FULL.fullmatch(rows[0]["message"])
        assert match, rows[0]["message"]
        assert f"/captures/{capture_id}/" in match["file"]
        assert rows[0]["severity"] == "error"
    assert summary.exit_code == 1
    with duckdb.connect(str(summary.output_dir / "results.duckdb"), read_only=True) as con:
        stored = dict(con.execute("SELECT capture_id, qc FROM captures").fetchall())
    assert {i for i, qc in stored.items() if "disk_full" in qc.split(";")} == bad


@pytest.mark.parametrize("fault", ["one_capture", "disk_fills"])
def test_disk_full_flags_the_capture_and_a_rerun_completes_it(tmp_path, monkeypatch, fault):
    """ENOSPC while writing rasters and markers: the capture is flagged "disk full ...: free
    space and rerun", no truncated file is left, the others are processed, the exit status is
    1, and a rerun with space completes it, recomputing nothing finished."""
    campaign = _campaign(tmp_path / "full")
    real = images._write_file
    counter = FullDisk(real)
    monkeypatch.setattr(images, "_write_file", counter)
    clean = _run(_copy(campaign, tmp_path / "clean"))
    assert clean.exit_code == 0
    if fault == "one_capture":
        disk, bad = FullDisk(real, captures=("C002",)), {"C002"}
    else:  # full from the middle of C002 on: every later write fails too
        budget = counter.written["C001"] + counter.written["C002"] // 2
        disk, bad = FullDisk(real, budget=budget), {"C002", "C003"}
    monkeypatch.setattr(images, "_write_file", disk)

    first = _run(campaign)
    assert disk.failed
    _check_flagged(first, bad)
    out = first.output_dir
    assert _leftovers(out) == []
    _rasters_without_marker_hold(out)
    finished = _finished(out)
    failed_steps = {
        (r.capture_id, s.step) for r in first.results for s in r.steps if s.status == "failed"
    }
    assert failed_steps and not failed_steps & finished  # no marker of what did not finish

    monkeypatch.setattr(images, "_write_file", real)  # space freed
    again = _run(campaign)
    assert again.exit_code == 0
    recomputed = {(c, s) for c, steps in _computed(again).items() for s in steps}
    assert not recomputed & finished, "a finished step was recomputed"
    assert {c for c, _ in recomputed} == bad
    pd.testing.assert_frame_equal(_traits(out), _traits(clean.output_dir))
    assert all((out / "captures" / i / "qc.json").is_file() for i in IDS)
    assert all(not steps for steps in _computed(_run(campaign)).values())


# ------------------------------------------------------- 2. images rewritten during the run
def _mean_step(name: str) -> Step:
    """A step that reads the master image and gives its mean (DN) and a raster."""

    def func(ctx: StepContext) -> StepOutput:
        arr = np.asarray(ctx.image(ctx.rig.master), dtype=np.float32)
        trait = TraitValue("image", f"{name}_mean", float(arr.mean()), "DN", name)
        return StepOutput(rasters={name: arr}, traits=[trait])

    return Step(name=name, func=func, sensors=(("master",),), outputs=(name,))


def _master_image(campaign: Path, capture_id: str) -> Path:
    return campaign.parent / "images" / f"{capture_id}_ms800.tif"


def _rewrite(path: Path) -> None:
    """New content for an image: every pixel + 500 DN (same size and type)."""
    arr = np.asarray(read_image(path))
    write_tiff(path, (arr.astype(np.int64) + 500).clip(0, 65535).astype(arr.dtype))


@contextmanager
def _rewritten_once(monkeypatch, path: Path, when: str, steps: tuple[Step, ...]) -> Iterator:
    """Steps that rewrite ``path`` once: after the first step read it (``after_read``), or
    between the moment its fingerprint is taken and the moment its pixels are read
    (``before_read``, in the image reader)."""
    state = {"done": False}

    def once() -> None:
        if not state["done"]:
            state["done"] = True
            _rewrite(path)

    if when == "before_read":
        reader = phenofuse.capture.read_image

        def read(p, sensor="image"):
            if Path(p) == path:
                once()
            return reader(p, sensor)

        monkeypatch.setattr(phenofuse.capture, "read_image", read)
        yield steps
    else:
        first = steps[0]

        def func(ctx: StepContext) -> StepOutput:
            out = first.func(ctx)
            if ctx.capture.capture_id == path.name.split("_")[0]:
                once()
            return out

        yield (replace(first, func=func), *steps[1:])
    assert state["done"]
    monkeypatch.undo()


@pytest.mark.parametrize("when", ["after_read", "before_read"])
def test_an_image_rewritten_during_the_run_is_flagged_not_cached(tmp_path, monkeypatch, when):
    """An image rewritten while its capture is processed: the steps that read it are flagged
    ``input_changed:<sensor>`` and get no cache marker (their result would be cached under a
    key that does not describe the pixels used); a rerun computes them from the new content
    and recomputes nothing else."""
    campaign = _campaign(tmp_path / "change")
    steps = (_mean_step("first"), _mean_step("second"))
    image = _master_image(campaign, "C002")
    with _rewritten_once(monkeypatch, image, when, steps) as patched:
        first = _run(campaign, steps=patched)
    by_id = {r.capture_id: r for r in first.results}
    assert by_id["C001"].status == by_id["C003"].status == "ok"
    assert by_id["C002"].status == "failed" and first.exit_code == 1
    changed = [q for q in by_id["C002"].qc if q["reason"] == "input_changed:ms800"]
    assert {q["step"] for q in changed} == {"first", "second"}
    assert str(image) in changed[0]["message"] and "rerun" in changed[0]["message"]
    out = first.output_dir
    assert not (out / "captures" / "C002" / ".steps").exists() or not any(
        (out / "captures" / "C002" / ".steps").iterdir()
    )
    assert not list((out / "captures" / "C002").glob("*.tif"))

    again = _run(campaign, steps=steps)
    assert _computed(again) == {"C001": [], "C002": ["first", "second"], "C003": []}
    new_mean = float(np.asarray(read_image(image), dtype=np.float32).mean())
    c002 = {t["trait"]: t["value"] for t in {r.capture_id: r for r in again.results}["C002"].traits}
    assert c002 == pytest.approx({"first_mean": new_mean, "second_mean": new_mean})
    assert all(not s for s in _computed(_run(campaign, steps=steps)).values())


# ------------------------------------------------------- 3. SIGKILL during the store flush
#: Runs campaigns in forked children of one interpreter (phenofuse is imported once) and
#: SIGKILLs each child at its moment: before/after the n-th DuckDB statement starting so.
_KILLER = r"""
import json, os, signal, sys
from phenofuse.pipeline import runner, store
from phenofuse.pipeline.runner import run_campaign

runner.FLUSH_EVERY = 1  # one transaction per capture


class Killing:
    def __init__(self, con, prefix, n, when):
        self._con, self._prefix, self._n, self._when, self._seen = con, prefix, n, when, 0

    def __getattr__(self, name):
        return getattr(self._con, name)

    def execute(self, sql, *args):
        hit = sql.lstrip().startswith(self._prefix)
        self._seen += hit
        if hit and self._seen == self._n and self._when == "before":
            os.kill(os.getpid(), signal.SIGKILL)
        result = self._con.execute(sql, *args)
        if hit and self._seen == self._n and self._when == "after":
            os.kill(os.getpid(), signal.SIGKILL)
        return result


outcomes = []
for campaign, prefix, n, when in json.loads(sys.argv[1]):
    pid = os.fork()
    if pid == 0:
        init = store.Store.__init__

        def patched(self, path, _init=init, _args=(prefix, n, when)):
            _init(self, path)
            self.con = Killing(self.con, *_args)

        store.Store.__init__ = patched
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 2)
        try:
            run_campaign(campaign, workers=1, progress=False, report=False)
        finally:
            os._exit(0)
    _, status = os.waitpid(pid, 0)
    outcomes.append(os.WTERMSIG(status) if os.WIFSIGNALED(status) else -os.WEXITSTATUS(status))
print(json.dumps(outcomes))
"""

#: (statement prefix, occurrence, kill before/after it, captures stored after the kill,
#: whether C003 was dropped from captures.csv after a first full run).
KILLS = [
    ("INSERT INTO traits", 1, "before", 0, False),  # inside the first transaction
    ("INSERT INTO qc (capture_id, step, reason, message, severity, run_id, fix) SELECT", 1,
     "after", 0, False),  # just before the first COMMIT
    ("INSERT INTO captures", 2, "after", 1, False),  # captures row inserted, traits not yet
    ("DELETE FROM traits WHERE capture_id IN", 3, "before", 2, False),  # between two
    ("UPDATE runs SET finished_at", 1, "before", 3, False),  # all recorded and exported
    ("DELETE FROM qc WHERE capture_id NOT IN", 1, "before", 3, True),  # dropping C003
]  # fmt: skip


def _drop_capture(campaign: Path, capture_id: str) -> None:
    manifest = campaign.parent / "captures.csv"
    df = pd.read_csv(manifest, dtype=str, keep_default_na=False)
    df[df.capture_id != capture_id].to_csv(manifest, index=False)


def _consistent(db: Path, clean: pd.DataFrame, n_captures: int) -> None:
    """The store opens; it holds ``n_captures`` captures, each with exactly the trait rows of
    a clean run; no trait or qc row without its capture row; the killed run is "running"."""
    with duckdb.connect(str(db)) as con:
        ids = {r[0] for r in con.execute("SELECT capture_id FROM captures").fetchall()}
        traits = con.execute("SELECT * FROM traits").df()
        qc_ids = {
            r[0]
            for r in con.execute(
                "SELECT capture_id FROM qc WHERE step NOT IN ('validate', 'manifest')"
            ).fetchall()
        }
        status = [r[0] for r in con.execute("SELECT status FROM runs").fetchall()]
    assert len(ids) == n_captures
    assert set(traits.capture_id) <= ids and qc_ids <= ids
    keys = ["capture_id", "organ", "trait", "step"]
    mine = clean[clean.capture_id.isin(ids)].reset_index(drop=True)
    stored = traits.sort_values(keys).reset_index(drop=True)
    pd.testing.assert_frame_equal(stored, mine, check_dtype=bool(ids))  # empty: object
    assert status.count("running") == 1  # the killed run never finished


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "fork"), reason="the killer forks (POSIX)")
def test_a_kill_during_the_store_flush_loses_nothing(tmp_path):
    """SIGKILL at 6 moments of the DuckDB writes (inside a transaction, before its commit,
    between two, after the export, while dropping a capture no longer in the manifest): the
    store opens, holds whole captures only, and a rerun recomputes nothing the markers say
    finished and gives the clean run's table."""
    template = _campaign(tmp_path / "template")
    clean = _traits(_run(_copy(template, tmp_path / "clean")).output_dir)
    plan = []
    for i, (prefix, n, when, _, drop) in enumerate(KILLS):
        campaign = _copy(template, tmp_path / f"kill{i}")
        if drop:
            _run(campaign)
            _drop_capture(campaign, "C003")
        plan.append((str(campaign), prefix, n, when))
    done = subprocess.run(
        [sys.executable, "-c", _KILLER, json.dumps(plan)],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert json.loads(done.stdout) == [int(signal.SIGKILL)] * len(KILLS), done.stderr[-2000:]
    for (campaign, *_), (*_, stored, drop) in zip(plan, KILLS, strict=True):
        out = Path(campaign).parent / "results"
        _consistent(out / "results.duckdb", clean, stored)
        finished = _finished(out)
        assert len(finished) >= stored * 6  # every stored capture has its markers
        again = _run(Path(campaign))
        recomputed = {(c, s) for c, steps in _computed(again).items() for s in steps}
        assert not recomputed & finished, "a finished step was recomputed"
        expected = clean[clean.capture_id != "C003"].reset_index(drop=True) if drop else clean
        pd.testing.assert_frame_equal(_traits(out), expected)
        with duckdb.connect(str(out / "results.duckdb"), read_only=True) as con:
            runs = [r[0] for r in con.execute("SELECT status FROM runs").fetchall()]
        assert sorted(runs) == ["finished"] * (1 + drop) + ["interrupted"]
