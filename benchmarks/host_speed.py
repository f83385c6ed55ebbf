"""How fast this host is right now, on a fixed workload shaped like the test
suite's (Python tracing, XLA compilation, a little numerics), so that two
suite timings taken hours apart can be told apart from the host's own drift.

    python benchmarks/host_speed.py          # ~10 s; prints one JSON line

The workload never changes: ``python_s`` a pure-Python loop, ``compile_s`` the
trace and XLA compilation (with the suite's cheap settings, no persistent
cache) of a fixed scalar program like a serial arm's model, ``run_s`` a
float64 matrix product. Each figure is the best of three in process CPU
seconds; ``docs/testing.md`` gives the suite's timings beside them.
"""

from __future__ import annotations

import json
import os
import sys
import time

os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_fusion_emitters=false").strip()
os.environ["JAX_COMPILATION_CACHE_DIR"] = ""

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_enable_x64", True)


def _python() -> None:
    acc = 0
    for i in range(10_000_000):
        acc += i % 7
    assert acc > 0


def _program(k: int):
    # A chain of scalar trigonometry and products, ~1,500 operations: the shape
    # of the serial-arm model programs whose compilation dominates the suite.
    def f(x):
        out = []
        for i in range(k):
            c, s = jnp.cos(x[i % 3] + 0.1 * i), jnp.sin(x[(i + 1) % 3] - 0.2 * i)
            out.append(c * s + x[(i + 2) % 3] * c)
        return jnp.stack(out)
    return f


def _compile(k: int = 300) -> None:
    jax.jit(jax.vmap(_program(k))).lower(jnp.ones((4, 3))).compile()


def _run() -> None:
    a = np.random.default_rng(0).normal(size=(600, 600))
    for _ in range(5):
        a = a @ a / 600.0


def best_cpu(fn, rounds: int = 3) -> float:
    best = np.inf
    for _ in range(rounds):
        t0 = time.process_time()
        fn()
        best = min(best, time.process_time() - t0)
    return round(float(best), 3)


def main() -> int:
    jax.jit(lambda x: x + 1)(1.0)  # start the backend outside the timings
    figures = {"python_s": best_cpu(_python), "compile_s": best_cpu(_compile), "run_s": best_cpu(_run)}
    figures.update(time_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                   loadavg=os.getloadavg()[0] if hasattr(os, "getloadavg") else None)
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    sys.exit(main())
