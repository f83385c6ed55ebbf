"""Reproduce the paper's simulations: trajectories, figures, animations and one
page per run (out/examples/reproduce/index.html).

    python examples/reproduce.py                      # all four, 20 s each (about a minute)
    python examples/reproduce.py --horizon 2 sim2     # a quicker look at one
"""

import argparse
import pathlib

import jax  # noqa: E402
jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax
from mrmjax import cli

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("scenarios", nargs="*", default=list(mrmjax.BUILTIN), help="embedded names (default: all four)")
ap.add_argument("--horizon", type=float, default=None, help="seconds (default: each scenario's own, 20 s)")
ap.add_argument("--out", default="out/examples/reproduce")
args = ap.parse_args()

out = pathlib.Path(args.out)
out.mkdir(parents=True, exist_ok=True)
metrics = {}
for name in args.scenarios:
    # As `mrmjax reproduce`: NAME.npz, figures, and for the controllers NAME.gif.
    fps = 25.0 if name in cli.ANIMATED else None
    name, m = cli.run_scenario(name, out, horizon=args.horizon, fps=fps)
    metrics[name] = m
cli.write_metrics(out, metrics)  # metrics.json and index.html
print(f"open {out / 'index.html'}")
