"""Benchmark of the simulator: prints seconds.

* the ``small`` preset (2 plots x 2 dates x 2 captures + 4 panel captures, quarter
  resolution), target < 60 s on 2 cores;
* one full-resolution 9-sensor canopy capture (thesis rig), target < 30 s.

Usage: ``.venv/bin/python benchmarks/simulate.py [--skip-full]``
"""

from __future__ import annotations

import sys
import tempfile
import time

from phenofuse.simulate import simulate_campaign, simulate_capture


def main() -> None:
    simulate_capture(stage_bbch=65, resolution_scale=0.05, seed=0)  # warm-up (imports, JIT)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        simulate_campaign(tmp, preset="small", seed=0)
        small = time.perf_counter() - t
    print(f"small preset (12 captures, scale 0.25): {small:.1f} s (target < 60 s)")
    if "--skip-full" in sys.argv:
        return
    t = time.perf_counter()
    simulate_capture(stage_bbch=65, resolution_scale=1.0, seed=0)
    full = time.perf_counter() - t
    print(f"one full-resolution 9-sensor capture: {full:.1f} s (target < 30 s)")


if __name__ == "__main__":
    main()
