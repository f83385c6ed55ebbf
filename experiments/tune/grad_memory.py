"""Peak memory of one reverse-mode gradient of the tuning loss against the
horizon, from XLA's memory analysis of the compiled program, with
and without checkpointing.

    python experiments/tune/grad_memory.py [--batch 64] [--horizons 2 5 10 20]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax
from mrmjax import tune


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--horizons", type=float, nargs="*", default=[2.0, 5.0, 10.0, 20.0])
    ap.add_argument("--no-plain", action="store_true", help="skip the un-checkpointed programs")
    args = ap.parse_args()
    cfg = tune.load_config("experiments/tune/small.toml")
    theta = {k: jnp.log(getattr(cfg.base.params.gains, k)) for k in cfg.tune}
    states = tune.draw_states(cfg, cfg.base.params, jax.random.PRNGKey(0), args.batch)
    rows = []
    for ckpt in (True, False) if not args.no_plain else (True,):
        integ = mrmjax.RK4(dt=1e-3, schedule=((1.0, 2.5e-5),), checkpoint=ckpt)
        for h in args.horizons:
            loss = tune.make_loss(cfg, h, integ)
            t = time.perf_counter()
            compiled = jax.jit(jax.grad(lambda th, s: loss(th, s)[0])).lower(theta, states).compile()
            mem = compiled.memory_analysis()
            steps = sum(n * m for n, m, _ in mrmjax.rk4_segments(integ, h, 0.01))
            row = {"checkpoint": ckpt, "horizon": h, "steps": steps, "batch": args.batch,
                   "temp_MiB": round(mem.temp_size_in_bytes / 2**20, 1),
                   "argument_MiB": round(mem.argument_size_in_bytes / 2**20, 2),
                   "compile_s": round(time.perf_counter() - t, 1)}
            rows.append(row)
            print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
