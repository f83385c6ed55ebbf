"""Tune the controller's gains (tune.toml), then compare paper and tuned gains
on held-out scenarios: evaluation.json, tuned.toml, figures, index.html.

    python examples/tune.py [--steps N] [--batch B] [--horizon T] [--val-n N]
                            [--eval-n N] [--eval-horizon T] [--out DIR]
"""

import argparse
import dataclasses
import pathlib

import jax  # noqa: E402
jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
from mrmjax import tune

HERE = pathlib.Path(__file__).parent
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--steps", type=int, help="optimiser steps (default: the file's, 10)")
ap.add_argument("--batch", type=int, help="scenarios per step (default 4)")
ap.add_argument("--horizon", type=float, help="training horizon [s] (default 1)")
ap.add_argument("--val-n", type=int, help="validation scenarios (default 8)")
ap.add_argument("--eval-n", type=int, help="held-out scenarios (default 8)")
ap.add_argument("--eval-horizon", type=float, help="held-out horizon [s] (default 5)")
ap.add_argument("--out", default="out/examples/tune")
args = ap.parse_args()

cfg = tune.load_config(HERE / "tune.toml")  # every entry checked before anything compiles
given = lambda **kw: {k: v for k, v in kw.items() if v is not None}
cfg = dataclasses.replace(cfg, **given(horizon=args.horizon),
                          optimizer=cfg.optimizer | given(steps=args.steps, batch=args.batch),
                          validation=cfg.validation | given(n=args.val_n),
                          evaluation=cfg.evaluation | given(n=args.eval_n, horizon=args.eval_horizon))
report = tune.run(cfg, pathlib.Path(args.out))
print(f"held-out ISE, tuned / paper gains: {report.get('ise_mean_ratio', float('nan')):.3g}")
