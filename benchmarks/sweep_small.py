"""The wall-clock budget of the example sweep: ``experiments/sweeps/small.toml``
(512 teams) must finish in under 3 minutes on this 2-core machine, with every
scenario complete and finite. A performance budget, so it lives here and not in
the test suite (``make bench`` runs it; ``make bench-sweep`` alone).

    PYTHONPATH=. python benchmarks/sweep_small.py [--budget 180] [--cpu-devices N]

Prints the wall time and the figures of ``summary.json``; exits 1 if the budget
or a health check fails.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", type=float, default=180.0, help="seconds, compile included")
    ap.add_argument("--cpu-devices", type=int, default=None)
    args = ap.parse_args(argv)
    from mrmjax import sweep

    with tempfile.TemporaryDirectory() as tmp:
        extra = [] if args.cpu_devices is None else ["--cpu-devices", str(args.cpu_devices)]
        t0 = time.perf_counter()
        rc = sweep.sweep_main([str(ROOT / "experiments" / "sweeps" / "small.toml"), "--out", f"{tmp}/small", "--quiet",
                               *extra])
        wall = time.perf_counter() - t0
        body = json.loads(pathlib.Path(f"{tmp}/small/summary.json").read_text()) if rc == 0 else {}
    ok = rc == 0 and body.get("n_complete") == 512 and body.get("n_nonfinite") == 0 and wall < args.budget
    print(json.dumps({"wall_s": round(wall, 1), "budget_s": args.budget, "exit_code": rc,
                      "n_complete": body.get("n_complete"), "n_nonfinite": body.get("n_nonfinite"),
                      "timing": body.get("timing"), "ok": ok}, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
