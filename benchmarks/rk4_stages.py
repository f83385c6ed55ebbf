"""RK4's stages apart or in a loop (``mrmjax._integrate._rk4_from``): compile
and run time of the same programs both ways, each in a fresh process on one
core, XLA's defaults (``--suite-settings``: the test suite's, most
optimisations off).

    PYTHONPATH=. python benchmarks/rk4_stages.py [--rounds 2] [--suite-settings]

Cases: one team of Simulation 2 (controller (29), closed form) and of
Simulation 3 ((43), generic field) after their stiff phase
(``_common.warm_state``), ``rollout`` 1 s at RK4 1e-4 s; a batch of 1,024
perturbed teams of each in float32, ``rollout_batch`` 1 s at the step the
benchmarks use after the stiff phase (1e-3 s for (29), 5e-4 s for (43));
and the tuner's (43) gradient (tests/test_tune.py's gentle configuration:
2 teams, 0.3 s at 1 ms from a start RK4 is stable at, every step
rematerialised). Every run is checked finite. ``library`` is what mrmjax
does (``Field.unroll_rk4``: the generic field's batch keeps its stages
apart, every other field loops), the other two force every fixed step one
way. ``RK4_STAGES_BATCH`` sets the batch (default 1,024). Prints a Markdown table; the
figures in benchmarks/RESULTS.md came from it.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
CASES = ("team_sim2", "team_sim3", "batch_sim2", "batch_sim3", "grad_c43")
MODES = ("apart", "loop", "library")


def _child(case: str, mode: str) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np

    import mrmjax
    from mrmjax import _integrate, tune

    if mode != "library":  # every fixed step one way, whatever the field asks
        original, forced = _integrate._rk4_from, mode == "apart"
        _integrate._rk4_from = lambda f, y, t, h, k1, bar, unroll=True: original(f, y, t, h, k1, bar, forced)

    if case.startswith(("team", "batch")):
        import pickle

        sys.path.insert(0, str(ROOT / "benchmarks"))
        import _common

        controller = "c29" if case.endswith("sim2") else "c43"
        with open(os.environ["RK4_STAGES_WARM"], "rb") as fh:
            params, state = pickle.load(fh)[controller]
        health = lambda sol: (sol.ys["X"], sol.health.nonfinite)
        if case.startswith("team"):
            integ = mrmjax.RK4(dt=1e-4)
            fn = jax.jit(lambda s: health(mrmjax.rollout(params, s, 1.0, save_every=0.1, integrator=integ)))
            args, unit = (state,), 1e4
        else:
            cast = lambda a: a.astype(jnp.float32) if jnp.issubdtype(jnp.asarray(a).dtype, jnp.floating) else a
            batch = int(os.environ.get("RK4_STAGES_BATCH", "1024"))
            params, state = jax.tree.map(cast, params), jax.tree.map(cast, _common.perturbed(state, batch))
            integ = mrmjax.RK4(dt=_common.WARM[controller][2])
            fn = jax.jit(lambda s: health(mrmjax.rollout_batch(params, s, 1.0, save_every=0.1, integrator=integ)))
            args, unit = (state,), 1.0 / integ.dt
    else:
        sys.path.insert(0, str(ROOT / "tests"))
        from test_tune import gentle_cfg
        cfg = gentle_cfg("sim3")
        states = tune.draw_states(cfg, cfg.base.params, jax.random.PRNGKey(0), 2)
        theta = {k: jnp.log(getattr(cfg.base.params.gains, k)) for k in cfg.tune}
        fn, args, unit = tune.make_grad(cfg), (theta, states), 300
    t0 = time.process_time()
    compiled = fn.lower(*args).compile()
    compile_s = time.process_time() - t0
    out = jax.block_until_ready(compiled(*args))
    if case.startswith(("team", "batch")):
        assert np.all(np.isfinite(np.asarray(out[0]))) and not np.any(np.asarray(out[1])), f"{case} went non-finite"
    else:
        assert all(np.isfinite(np.asarray(v)).all() for v in jax.tree.leaves(out)), "the gradient is not finite"
    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t0)
    run_s = sorted(runs)[1]
    return {"compile_s": compile_s, "run_s": run_s, "us_per_step": run_s / unit * 1e6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--suite-settings", action="store_true")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    ap.add_argument("--warm", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.warm:
        import pickle

        import jax

        sys.path.insert(0, str(ROOT / "benchmarks"))
        import _common
        with open(a.warm, "wb") as fh:
            pickle.dump({c: jax.device_get(_common.warm_state(4, c)) for c in ("c29", "c43")}, fh)
        return
    if a.child:
        print(json.dumps(_child(*a.child)))
        return
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_ENABLE_X64="1", JAX_PLATFORMS="cpu")
    for key in ("JAX_COMPILATION_CACHE_DIR", "XLA_FLAGS", "JAX_DISABLE_MOST_OPTIMIZATIONS"):
        env.pop(key, None)
    if a.suite_settings:
        env.update(XLA_FLAGS="--xla_cpu_use_fusion_emitters=false", JAX_DISABLE_MOST_OPTIMIZATIONS="1")
    best: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        # The two teams after their stiff phase, computed once (float64, the spec's schedules).
        env["RK4_STAGES_WARM"] = warm = str(pathlib.Path(tmp) / "warm.pkl")
        subprocess.run([sys.executable, __file__, "--warm", warm], env=env, check=True)
        for _ in range(a.rounds):  # rounds interleave the modes
            for case in CASES:
                for mode in MODES:
                    out = subprocess.run(["taskset", "-c", "0", sys.executable, __file__, "--child", case, mode],
                                         env=env, capture_output=True, text=True, check=True).stdout
                    r = json.loads(out.strip().splitlines()[-1])
                    old = best.get((case, mode))
                    best[(case, mode)] = r if old is None else {k: min(old[k], r[k]) for k in r}
    print(f"XLA: {'the suite settings' if a.suite_settings else 'defaults'}; least of {a.rounds} rounds, one core\n")
    print("| case | " + " | ".join(f"{m} compile s | {m} µs/step" for m in MODES) + " |")
    print("|---|" + "---|---|" * len(MODES))
    for case in CASES:
        cells = [f"{best[(case, m)]['compile_s']:.2f} | {best[(case, m)]['us_per_step']:.1f}" for m in MODES]
        print(f"| {case} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
