"""Failures are not cached: a failed step is computed again on the next run; its traceback is
in run.log; ``keep_failures`` keeps the old behaviour."""

from __future__ import annotations

import json

from phenofuse.examples import tiny_campaign
from phenofuse.pipeline.framework import Step, StepContext, StepOutput, TraitValue
from phenofuse.pipeline.runner import run_campaign

CALLS = {"n": 0}


def flaky_step(ctx: StepContext) -> StepOutput:
    """Fails on its first call (a transient error), succeeds afterwards."""
    ctx.image(ctx.rig.master)
    CALLS["n"] += 1
    if CALLS["n"] == 1:
        raise RuntimeError("network share went away")
    return StepOutput(traits=[TraitValue("image", "flaky", 1.0, "1", "flaky")])


FLAKY = Step(name="flaky", func=flaky_step, sensors=(("master",),))


def test_a_failed_step_runs_again_and_its_traceback_is_logged(tmp_path):
    CALLS["n"] = 0
    campaign = tiny_campaign(tmp_path / "c", n_captures=1, n_plots=1, seed=1)
    first = run_campaign(campaign, workers=1, progress=False, steps=(FLAKY,), report=False)
    assert first.results[0].status == "failed" and first.exit_code == 1
    events = [json.loads(line) for line in (first.output_dir / "run.log").open()]
    failed = [e for e in events if e["event"] == "step" and e["status"] == "failed"]
    assert "RuntimeError: network share went away" in failed[0]["traceback"]
    assert "flaky_step" in failed[0]["traceback"]
    kept = run_campaign(
        campaign, workers=1, progress=False, steps=(FLAKY,), report=False, keep_failures=True
    )
    assert kept.results[0].status == "failed" and kept.results[0].computed == []
    assert CALLS["n"] == 1  # reused, not run
    again = run_campaign(campaign, workers=1, progress=False, steps=(FLAKY,), report=False)
    assert again.results[0].status == "ok" and again.results[0].computed == ["flaky"]
    assert again.exit_code == 0
