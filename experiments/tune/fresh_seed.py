"""The tuned gains of a ``mrmjax tune`` folder against the paper's on a fresh
held-out set: ``n`` scenarios drawn from a seed the tuning never used (neither
its training, validation nor held-out seed), exact ``sgn``, adaptive
integrator, the evaluation horizon. Writes ``DIR/fresh_seed_<seed>.json``.

    python experiments/tune/fresh_seed.py TUNE.toml DIR [--seed 777] [--n N]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
from mrmjax import tune


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("dir", help="the tuning folder (its evaluation.json holds the tuned gains)")
    ap.add_argument("--seed", type=int, default=777)
    ap.add_argument("--n", type=int, help="scenarios (default: the file's evaluation.n)")
    args = ap.parse_args()
    cfg = tune.load_config(args.config)
    used = {cfg.optimizer["seed"], cfg.validation["seed"], cfg.evaluation["seed"]}
    if args.seed in used:
        raise SystemExit(f"--seed {args.seed} is one the tuning used ({sorted(used)}): give a fresh one")
    out = pathlib.Path(args.dir)
    ev = json.loads((out / "evaluation.json").read_text())
    n, horizon = args.n or cfg.evaluation["n"], float(cfg.evaluation["horizon"])
    states = tune.draw_states(cfg, cfg.base.params, jax.random.PRNGKey(args.seed), n)
    t0 = time.perf_counter()
    paper = tune.evaluate_gains(cfg, cfg.base.params.gains, states, horizon)
    theta = {k: jnp.log(jnp.asarray(v)) for k, v in ev["tuned_gains"].items()}
    tuned = tune.evaluate_gains(cfg, tune.gains_from(theta, cfg.base.params.gains), states, horizon)
    strip = lambda r: {k: v for k, v in r.items() if not k.startswith("_")}
    body = {"seed": args.seed, "n": n, "horizon": horizon, "paper": strip(paper), "tuned": strip(tuned),
            "tuned_gains": ev["tuned_gains"], "ise_mean_ratio": tuned["ise_mean"] / paper["ise_mean"],
            "peak_torque_ratio": tuned["peak_torque_max"] / paper["peak_torque_max"],
            "wall_s": time.perf_counter() - t0}
    (out / f"fresh_seed_{args.seed}.json").write_text(json.dumps(body, indent=2) + "\n")
    for k in ("ise_mean", "ise_max", "peak_torque_max", "nonfinite_fraction"):
        print(f"{k:>18}: paper {paper[k]}  tuned {tuned[k]}")
    print(f"seed {args.seed}: ISE ratio {body['ise_mean_ratio']:.3f}, peak torque ratio {body['peak_torque_ratio']:.3f}")


if __name__ == "__main__":
    main()
