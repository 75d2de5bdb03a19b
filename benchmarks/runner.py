"""Runner overhead and parallel speed-up, measured in one run.

* overhead: a no-op step on 200 captures, serial executor, per capture (hashing inputs, cache
  markers, DuckDB transaction, run log); target < 50 ms per capture;
* speed-up: a CPU-bound step (~1 s per capture) on 12 captures, 2 workers over 1 (pool
  start-up included; other load on the machine lowers it).

Run: ``.venv/bin/python benchmarks/runner.py``
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

from phenofuse.examples import tiny_campaign
from phenofuse.pipeline.framework import Step, StepContext, StepOutput, TraitValue
from phenofuse.pipeline.runner import run_campaign


def noop(ctx: StepContext) -> StepOutput:
    """Does nothing: what is left is the runner's own cost."""
    return StepOutput(traits=[TraitValue("image", "noop", 0.0, "1", "noop")])


def busy(ctx: StepContext) -> StepOutput:
    """About 1 s of single-threaded image filtering."""
    img = ctx.image("ms800").astype(np.float32)
    acc = 0.0
    for _ in range(300):
        acc += float(ndimage.uniform_filter(img, 15).mean())
    return StepOutput(traits=[TraitValue("image", "busy", acc, "1", "busy")])


NOOP = (Step("noop", noop, sensors=(("master",),)),)
BUSY = (Step("busy", busy, sensors=(("master",),)),)


def main() -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        small = tiny_campaign(tmp / "noop", n_captures=200, n_plots=10, size=(32, 40))
        t0 = time.perf_counter()
        s = run_campaign(small, workers=1, progress=False, steps=NOOP)
        wall = time.perf_counter() - t0
        overhead_ms = 1000 * wall / s.n_captures
        cached_t0 = time.perf_counter()
        run_campaign(small, workers=1, progress=False, steps=NOOP)
        cached_ms = 1000 * (time.perf_counter() - cached_t0) / s.n_captures

        busy_c = tiny_campaign(tmp / "busy", n_captures=12, n_plots=4, size=(512, 640))
        times = {}
        for workers in (1, 2):
            t0 = time.perf_counter()
            run_campaign(busy_c, workers=workers, progress=False, steps=BUSY, force=True)
            times[workers] = time.perf_counter() - t0
    result = {
        "noop_overhead_ms_per_capture": round(overhead_ms, 2),
        "noop_cached_rerun_ms_per_capture": round(cached_ms, 2),
        "busy_1_worker_s": round(times[1], 2),
        "busy_2_workers_s": round(times[2], 2),
        "speedup_2_over_1": round(times[1] / times[2], 2),
        "target_overhead_ms": 50,
    }
    print(json.dumps(result, indent=2))
    out = Path(__file__).parent / "results" / "runner.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
