"""The gradient under the three checkpoint levels against the tuner's default
memory budget, interleaved (issue 14; ``benchmarks/RESULTS.md``, "Where the
gradient's time goes"): ratios to the forward rollout in wall and CPU
seconds, least and median of the rounds.

    PYTHONPATH=. python benchmarks/gradient_ab.py BATCH HORIZON ROUNDS [BUDGET]
"""

import statistics
import sys
import time

sys.path.insert(0, __import__("pathlib").Path(__file__).resolve().parent.as_posix())

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import mrmjax  # noqa: E402
from _common import perturbed, tracking_cost, warm_state  # noqa: E402
from gradient_profile import compiled  # noqa: E402


def main(batch: int, horizon: float, rounds: int, budget: float = 256.0) -> None:
    params, s = warm_state(4, "c29", jnp.float64)
    states = perturbed(s, batch)
    args = (params.gains, params, states)

    cost_for = lambda integ: tracking_cost(horizon, integ)

    progs = {"forward": compiled(cost_for(mrmjax.RK4(dt=1e-3)), *args)[0]}
    for name, kw in (("three levels", dict(checkpoint=True)),
                     (f"budget {budget:g}", dict(checkpoint=True, memory_budget=budget))):
        progs[name] = compiled(jax.grad(cost_for(mrmjax.RK4(dt=1e-3, **kw))), *args)[0]
    for p in progs.values():
        jax.block_until_ready(p(*args))
    wall = {k: [] for k in progs}
    cpu = {k: [] for k in progs}
    for _ in range(rounds):
        for k, p in progs.items():
            t0, c0, n = time.perf_counter(), time.process_time(), 0
            while time.perf_counter() - t0 < 0.3 or n == 0:
                jax.block_until_ready(p(*args))
                n += 1
            wall[k].append((time.perf_counter() - t0) / n)
            cpu[k].append((time.process_time() - c0) / n)
    for how, pick in (("least", min), ("median", statistics.median)):
        print(f"batch {batch}, {horizon:g} s, {how}: wall " + ", ".join(f"{k} {pick(v) / pick(wall['forward']):.2f}"
                                                                       for k, v in wall.items())
              + "; CPU " + ", ".join(f"{k} {pick(v) / pick(cpu['forward']):.2f}" for k, v in cpu.items()))


if __name__ == "__main__":
    main(int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3]), *(float(a) for a in sys.argv[4:5]))
