"""One evaluation of the network field in its batch layouts: the generic
pipeline's component-major batch (``mrmjax._system.MinorField``, leaves
``(*c, N, B)``) against the closed form's columns (``ColumnField``, sim2's
controller (29) on the paper's arm only), per agent and evaluation.

For each scenario: ns per agent and field evaluation (the least CPU time of
repeats, ``time.process_time``; pin the process to one core, ``taskset -c 0``),
XLA's flops and bytes per agent, the compile time, and how many sines and
cosines the compiled program computes (XLA's CPU fusion recomputes a shared
one in every consumer unless it is kept: ``mrmjax.robots._scalar.sincos``).

    taskset -c 0 python benchmarks/field_layouts.py [sim2 planar2_generic ...] [--batch 4096] [--dtype float32]
"""

from __future__ import annotations

import argparse
import pathlib
import re
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, str(pathlib.Path(__file__).parent))
import _common as C  # noqa: E402

import mrmjax  # noqa: E402
from mrmjax._closed_form import ColumnField  # noqa: E402
from mrmjax._system import MinorField  # noqa: E402


def measure(field, states, n_agents: int, dtype, repeats: int = 7) -> dict:
    y = field.to_y(states)
    t = jnp.asarray(0.1, dtype)
    t0 = time.process_time()
    compiled = jax.jit(lambda y_, t_: field.rates(y_, t_)).lower(y, t).compile()
    compile_s = time.process_time() - t0
    jax.block_until_ready(compiled(y, t))
    cpu = []
    for _ in range(repeats):
        t0 = time.process_time()
        jax.block_until_ready(compiled(y, t))
        cpu.append(time.process_time() - t0)
    n = states.q.shape[0] * n_agents
    cost = compiled.cost_analysis()
    cost = (cost[0] if isinstance(cost, list) else cost) or {}
    text = compiled.as_text()
    return dict(ns_per_agent=min(cpu) / n * 1e9, flops_per_agent=cost.get("flops", 0.0) / n,
                bytes_per_agent=cost.get("bytes accessed", 0.0) / n, compile_s=compile_s,
                sines=len(re.findall(r" sine\(", text)), cosines=len(re.findall(r" cosine\(", text)))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenarios", nargs="*", default=["sim2", "planar2_generic"])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--dtype", default="float32")
    args = ap.parse_args(argv)
    dtype = getattr(jnp, args.dtype)
    for name in args.scenarios:
        sc = mrmjax.load_scenario(name, dtype=dtype)
        states = C.perturbed(sc.state0, args.batch)
        fields = {"component-major (generic)": MinorField(sc.params, batch=True)}
        if name == "sim2":
            fields["columns (closed form)"] = ColumnField(sc.params, batch_minor=True)
        for label, field in fields.items():
            r = measure(field, states, sc.params.n_agents, dtype)
            print(f"{name:>16} {label:>26}: {r['ns_per_agent']:7.1f} ns/agent-evaluation, "
                  f"{r['flops_per_agent']:6.0f} flops, {r['bytes_per_agent']:6.0f} bytes, "
                  f"{r['sines']} sin + {r['cosines']} cos, compile {r['compile_s']:.1f} s", flush=True)


if __name__ == "__main__":
    main()
