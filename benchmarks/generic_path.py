"""The generic (autodiff-regressor) path against the closed form: compile time
and RK4 throughput of a batch of teams, per embedded scenario.

For each scenario and dtype: one RK4 rollout of ``--steps`` steps of 25 µs from t = 0 over
a batch of ``--batch`` perturbed teams (``mrmjax.rollout_batch``: the closed
form's batch-minor path for sim2, the generic pipeline's component-major batch
otherwise, and for ``sim2:generic``, the paper's hand-derived arm through it),
compiled apart from the run; agent-steps/s from the median wall time of
repeats and from the least CPU time (``time.process_time``: what a shared,
loaded machine inflates least; run it pinned to one core, ``taskset -c 0``,
so CPU time is one core's), XLA's flops per agent-step, and the load average
at the row. ``python benchmarks/generic_path.py [--batch 4096]`` writes
``benchmarks/generic_path.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import _common as C  # noqa: E402

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax  # noqa: E402

HERE = pathlib.Path(__file__).parent
SCENARIOS = ("sim2", "sim2:generic", "planar2_generic", "spatial3", "mixed3")


def measure(name: str, dtype, batch: int, steps: int, repeats: int) -> dict:
    """One row; ``NAME:generic`` runs ``NAME`` through the generic pipeline
    even where the closed form applies (the paper's hand-derived arm)."""
    scenario, _, forced = name.partition(":")
    sc = mrmjax.load_scenario(scenario, dtype=dtype)
    if forced:  # Params.implementation = "generic": never the registered closed form
        sc = dataclasses.replace(sc, params=sc.params.replace(implementation="generic"))
    states = C.perturbed(sc.state0, batch)
    h = 2.5e-5  # the stiff start's step: every member stays finite from t = 0
    integ = mrmjax.RK4(dt=h)
    fn = lambda p, s: mrmjax.rollout_batch(p, s, steps * h, save_every=steps * h, integrator=integ,
                                           save=C.x_save).final.q
    compiled, compile_s = C.compile_fn(fn, sc.params, states)
    tm = C.time_call(compiled, sc.params, states, repeats=repeats)
    cpu = []
    for _ in range(repeats):
        t0 = time.process_time()
        C.block(compiled(sc.params, states))
        cpu.append(time.process_time() - t0)
    agent_steps = batch * sc.params.n_agents * steps
    flops = C.flops_of(compiled)
    return dict(scenario=name, dtype=jnp.dtype(dtype).name, batch=batch, n_agents=sc.params.n_agents, steps=steps,
                compile_s=round(compile_s, 2), seconds=tm, agent_steps_per_s=agent_steps / tm["median"],
                cpu_s=min(cpu), agent_steps_per_cpu_s=agent_steps / min(cpu), load=os.getloadavg()[0],
                flops_per_agent_step=None if flops is None else flops / agent_steps,
                path="closed form" if mrmjax.implementation(sc.params) is not None else "generic")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    ap.add_argument("--dtypes", nargs="*", default=["float32", "float64"])
    ap.add_argument("--out", default=str(HERE / "generic_path.json"))
    args = ap.parse_args(argv)
    rows = []
    for name in args.scenarios:
        for dname in args.dtypes:
            r = measure(name, getattr(jnp, dname), args.batch, args.steps, args.repeats)
            rows.append(r)
            print(f"{name:>16} {dname}: compile {r['compile_s']:.1f} s, {r['agent_steps_per_s']:.3g} agent-steps/s "
                  f"(wall), {r['agent_steps_per_cpu_s']:.3g} per CPU s ({r['path']}), "
                  f"{r['flops_per_agent_step'] or float('nan'):.3g} flops/agent-step, load {r['load']:.1f}", flush=True)
    res = dict(machine=C.machine(), rows=rows)
    C.write_json(pathlib.Path(args.out), res)
    return res


if __name__ == "__main__":
    main()
