"""Benchmark: campaign throughput on a local Dask cluster of 1 and 2 workers.

Run:  python benchmarks/bench_campaign.py [--runs 8] [--duration 2]

Runs ``swarmshape campaign paper-circle --runs R --vary seed --duration T`` twice, with
``--workers 1`` and ``--workers 2``, each into a fresh temporary directory and with a
warm compiled-code cache (the first compile is not the campaign's cost), and prints
runs per minute: the campaign's wall time from the first submission to the last row,
cluster start-up excluded, and the whole command's wall time, start-up included.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("SWARMSHAPE_CACHE", tempfile.mkdtemp(prefix="swarmshape-bench-"))

from swarmshape import campaign as cp
from swarmshape.cli import main as cli


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=8)
    ap.add_argument("--duration", type=float, default=2.0)
    args = ap.parse_args()
    base = ["campaign", "paper-circle", "--runs", str(args.runs), "--vary", "seed", "--duration", str(args.duration)]
    with tempfile.TemporaryDirectory() as tmp:
        cli([*base[:3], "1", *base[4:], "--workers", "1", "--out", str(Path(tmp) / "warm")])  # compile once
        rows = []
        for w in (1, 2):
            out = Path(tmp) / f"w{w}"
            t0 = time.perf_counter()
            code = cli([*base, "--workers", str(w), "--out", str(out)])
            total = time.perf_counter() - t0
            s = cp.summarise(cp.read_journal(out), ["seed"], args.runs, {})
            facts = json.loads((out / "summary.json").read_text())
            rows.append((w, code, s["completed_runs"], facts["runs_per_minute"], 60.0 * args.runs / total))
    print(f"\npaper-circle, {args.runs} runs of {args.duration:g} s (100 robots), local Dask cluster:")
    print("workers | exit | runs | runs/min (campaign) | runs/min (whole command)")
    for w, code, n, rpm, rpm_all in rows:
        print(f"{w:7d} | {code:4d} | {n:4d} | {rpm:19.1f} | {rpm_all:24.1f}")
    print(f"speed-up with 2 workers: {rows[1][3] / rows[0][3]:.2f}x (campaign), {rows[1][4] / rows[0][4]:.2f}x (whole command)")


if __name__ == "__main__":
    main()
