"""Import time of what `rsobench evaluate` needs for a classical method, in fresh interpreters.

Usage: python benchmarks/bench_import.py [MODULE ...] [--runs N]

Prints the median wall time of ``import MODULE`` over N fresh interpreters (default:
the modules ``rsobench evaluate gk-tikhonov`` loads) and which of torch, bpy and
astropy the import pulled in. Quote ratios against a baseline measured in the same run:
this machine is shared and noisy.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys

DEFAULT = ["rsobench.bench.evaluate", "rsobench.bench.leaderboard"]
PROBE = ("import sys, time; t = time.perf_counter(); import {module}; dt = time.perf_counter() - t; "
         "import json; print(json.dumps({{'seconds': dt, 'heavy': sorted(m for m in ('torch', 'bpy', 'astropy') "
         "if m in sys.modules)}}))")


def measure(module: str, runs: int) -> dict:
    """Median import seconds of ``module`` over ``runs`` fresh interpreters."""
    times, heavy = [], []
    for _ in range(runs):
        out = subprocess.run([sys.executable, "-c", PROBE.format(module=module)], capture_output=True,
                             text=True, check=True)
        result = json.loads(out.stdout.strip().splitlines()[-1])
        times.append(result["seconds"])
        heavy = result["heavy"]
    return {"module": module, "median_s": statistics.median(times), "heavy": heavy}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("modules", nargs="*", default=DEFAULT)
    parser.add_argument("--runs", type=int, default=7)
    args = parser.parse_args()
    for module in ["numpy", *args.modules]:
        r = measure(module, args.runs)
        print(f"import {r['module']}: median {r['median_s'] * 1e3:.0f} ms over {args.runs} runs; "
              f"heavy modules imported: {', '.join(r['heavy']) or 'none'}")


if __name__ == "__main__":
    main()
