"""Scale-out on Dask: one campaign run on 1 and 2 worker processes, in one go.

* ``local:1`` and ``local:2`` (``phenofuse run --scheduler local:N``): a LocalCluster of N
  single-threaded workers started and closed by each run, start-up included (what a user
  sees); scale-out efficiency ``t1 / (2 t2)``;
* with ``--tcp``: a real ``dask scheduler`` and ``dask worker --nthreads 1 --resources
  capture=1`` processes on loopback, each run after a warm-up run (workers started, phenofuse
  imported): the efficiency of the processing alone, 1 worker then 2.

Every run recomputes every step (``force``); no report, no analysis. Wall time depends on
what else runs on the machine: the 1-minute load average before and after is recorded.

Run: ``.venv/bin/python benchmarks/cluster.py [--captures 16] [--size 384x480] [--tcp]
[--no-json]``; writes ``benchmarks/results/cluster.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console

from phenofuse.examples import tiny_campaign
from phenofuse.pipeline.runner import run_campaign

QUIET = {"progress": False, "report": False, "analyse": False, "force": True}


def _timed(campaign: Path, **kw) -> dict:
    load0 = os.getloadavg()[0]
    t = time.perf_counter()
    s = run_campaign(campaign, console=Console(file=open(os.devnull, "w")), **QUIET, **kw)
    wall = time.perf_counter() - t
    assert s.status_counts.get("ok") == s.n_captures, s.status_counts
    return {
        "wall_s": round(wall, 2),
        "s_per_capture": round(wall / s.n_captures, 3),
        "load_average_1min": [round(load0, 2), round(os.getloadavg()[0], 2)],
    }


def _efficiency(t1: dict, t2: dict) -> float:
    return round(t1["wall_s"] / (2 * t2["wall_s"]), 3)


def _tcp(campaign: Path, folder: Path) -> dict:
    """1 then 2 warm workers of a real scheduler."""
    from distributed import Client

    sched_file = folder / "scheduler.json"
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "dask", "scheduler", "--host", "127.0.0.1", "--port", "0"]
            + ["--no-dashboard", "--scheduler-file", str(sched_file)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        while not sched_file.exists():
            time.sleep(0.05)
        time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        client = Client(address, timeout=30, set_as_default=False)
        result = {}
        for n in (1, 2):
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-m", "dask", "worker", address, "--nthreads", "1"]
                    + ["--resources", "capture=1", "--no-dashboard", "--host", "127.0.0.1"]
                    + ["--local-directory", str(folder / f"worker{n}")],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
            client.wait_for_workers(n, timeout=120)
            _timed(campaign, scheduler=address)  # warm-up: imports, first capture
            result[f"tcp_{n}_warm"] = _timed(campaign, scheduler=address)
        client.close()
    finally:
        for p in procs:
            p.kill()
            p.wait()
    return result


def main() -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--captures", type=int, default=16, help="canopy captures (default 16)")
    ap.add_argument("--size", default="384x480", help="image size HxW in px (default 384x480)")
    ap.add_argument("--tcp", action="store_true", help="also a real scheduler, warm workers")
    ap.add_argument("--no-json", action="store_true", help="do not write the results file")
    args = ap.parse_args()
    h, w = (int(v) for v in args.size.lower().split("x"))
    result: dict = {
        "cpus": os.cpu_count(),
        "captures": args.captures,
        "size_px": [h, w],
    }
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        campaign = tiny_campaign(
            tmp / "campaign", n_captures=args.captures, n_plots=4, seed=1, size=(h, w)
        )
        _timed(campaign, workers=1)  # warm-up of this process (imports, first capture)
        result["serial_j1"] = _timed(campaign, workers=1)
        for n in (1, 2):
            result[f"local_{n}"] = _timed(campaign, scheduler=f"local:{n}")
        result["efficiency_local"] = _efficiency(result["local_1"], result["local_2"])
        if args.tcp:
            result.update(_tcp(campaign, tmp))
            result["efficiency_tcp_warm"] = _efficiency(result["tcp_1_warm"], result["tcp_2_warm"])
    print(json.dumps(result, indent=2))
    if not args.no_json:
        out = Path(__file__).parent / "results" / "cluster.json"
        out.parent.mkdir(exist_ok=True)
        out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
