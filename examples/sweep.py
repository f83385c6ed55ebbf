"""A Monte Carlo sweep (sweep.toml), then its report: summary, plots, index.html.

    python examples/sweep.py [--n-scenarios N] [--horizon T] [--out DIR]
"""

import argparse
import pathlib
import tomllib

import jax  # noqa: E402
jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
from mrmjax import sweep

HERE = pathlib.Path(__file__).parent
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--n-scenarios", type=int, default=None, help="default: the file's, 64")
ap.add_argument("--horizon", type=float, default=None, help="seconds (default: the file's, 5 s)")
ap.add_argument("--out", default="out/examples/sweep")
args = ap.parse_args()

cfg = tomllib.loads((HERE / "sweep.toml").read_text())
if args.n_scenarios:
    cfg.update(n_scenarios=args.n_scenarios, chunk_size=min(cfg["chunk_size"], args.n_scenarios))
if args.horizon:
    cfg["horizon"] = args.horizon
spec = sweep.parse_sweep(cfg)  # every entry checked before anything compiles
body = sweep.run_sweep(spec, args.out, resume=pathlib.Path(args.out, "manifest.json").exists())
print(f"{body['n_settled']}/{body['n_complete']} teams settled below {spec['settle_threshold']} m")
sweep.report_main([args.out])  # summary.md, plots/*.png, index.html
