"""Benchmark of the simulator: prints seconds and writes ``benchmarks/results/simulate.json``.

* the ``small`` preset (2 plots x 2 dates x 2 captures + 4 panel captures, quarter
  resolution), target < 60 s on 2 cores;
* one full-resolution 9-sensor canopy capture (thesis rig), target < 30 s.

Wall time depends on what else runs on the machine: the process CPU time (all threads) and
the 1-minute load average before and after each run are recorded with it.

Usage: ``.venv/bin/python benchmarks/simulate.py [--skip-full] [--no-json]``
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path

from phenofuse.simulate import simulate_campaign, simulate_capture
from phenofuse.simulate.acquire import _workers

#: The same benchmark on the code before the speed work (commit 2a2ee31), same machine,
#: load average 6-9 on 2 cores; the author had reported 53-82 s and 110-122 s.
BEFORE = {"small_preset_s": 141.3, "full_capture_s": 149.5, "load_average_1min": "6-9"}


def _timed(fn) -> dict:
    load0 = os.getloadavg()[0]
    t, c = time.perf_counter(), time.process_time()
    fn()
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    return {
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "load_average_1min": [round(load0, 2), round(os.getloadavg()[0], 2)],
    }


def main() -> None:
    simulate_capture(stage_bbch=65, resolution_scale=0.05, seed=0)  # warm-up (imports, JIT)
    result = {"cpus": os.cpu_count(), "worker_threads": _workers(), "before": BEFORE}
    with tempfile.TemporaryDirectory() as tmp:
        small = _timed(lambda: simulate_campaign(tmp, preset="small", seed=0))
    result["small_preset"] = {**small, "target_s": 60}
    print(
        f"small preset (12 captures, scale 0.25): {small['wall_s']:.1f} s "
        f"(cpu {small['cpu_s']:.1f} s, load {small['load_average_1min']}) (target < 60 s)"
    )
    if "--skip-full" not in sys.argv:
        full = _timed(lambda: simulate_capture(stage_bbch=65, resolution_scale=1.0, seed=0))
        result["full_capture"] = {**full, "target_s": 30}
        print(
            f"one full-resolution 9-sensor capture: {full['wall_s']:.1f} s "
            f"(cpu {full['cpu_s']:.1f} s, load {full['load_average_1min']}) (target < 30 s)"
        )
    if "--no-json" not in sys.argv:
        out = Path(__file__).parent / "results" / "simulate.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
