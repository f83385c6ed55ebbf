"""Sampled-data execution against the continuous fixed-step rollout, per plant
sub-step: examples/gentle_1khz.toml over 2 s (2,000 samples of 4 RK4
sub-steps: 8,000 plant steps) with and without its noise/delay/loss, and the
continuous model with RK4 at 2.5e-4 s (8,000 steps), one team, float64.
Compile time apart from run time; CPU seconds (``time.process_time``) and wall
seconds, median of 3 runs after ``block_until_ready``.

    PYTHONPATH=. python experiments/perf/sampled.py
"""

import json
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax

HORIZON = 2.0


def measure(fn, *args):
    t0, c0 = time.perf_counter(), time.process_time()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_cpu = time.process_time() - c0
    walls, cpus = [], []
    for _ in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(compiled(*args))
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return dict(compile_cpu_s=round(compile_cpu, 2), run_wall_s=round(statistics.median(walls), 4),
                run_cpu_s=round(statistics.median(cpus), 4))


def main():
    sc = mrmjax.load_scenario("examples/gentle_1khz.toml")
    p, s0 = sc.params, sc.state0
    quiet = p.replace(sampling=mrmjax.sampling(p.n_agents, p.controller, 1e-3, substeps=4))
    rows = {
        "sampled, noise + delay + loss": measure(lambda p_, s: mrmjax.rollout(p_, s, HORIZON, save_every=0.01), p, s0),
        "sampled, exact sensors, no delay": measure(lambda p_, s: mrmjax.rollout(p_, s, HORIZON, save_every=0.01),
                                                    quiet, s0),
        "continuous RK4 2.5e-4": measure(lambda p_, s: mrmjax.rollout(p_, s, HORIZON, save_every=0.01,
                                                                       integrator=mrmjax.RK4(dt=2.5e-4)),
                                         p.replace(sampling=None), s0),
    }
    for name, r in rows.items():
        r["plant_steps_per_s_cpu"] = round(8000 / r["run_cpu_s"])
        print(f"{name:>34}: {r}")
    print(json.dumps({"device": str(jax.devices()[0]), "rows": rows}))


if __name__ == "__main__":
    main()
