"""``run.py``'s part ``tuned``: gains tuned for continuous time against gains tuned for
the 1 kHz noisy, delayed, lossy controller, on held-out 1 kHz noisy runs.

    python experiments/implementation/tuned_gains.py [--out DIR] [--quick] [--skip-tuning]

(also ``run.py``'s part ``tuned``, into ``results/tuned_1khz/``).

Tunes with ``tune_1khz.toml`` (``mrmjax tune``: its ``evaluation.json`` holds the
paper's and the 1 kHz-tuned gains on the held-out set), then evaluates the
continuous-tuned gains of ``experiments/tune/results/paper_c29/tuned.toml`` on
the same held-out set (same initial states, same noise and loss draws) and
writes ``DIR/comparison.json`` and ``DIR/comparison.md``.
"""

import argparse
import json
import pathlib
import sys
import time
import tomllib

import jax

jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax  # noqa: F401  (float64)
from mrmjax import tune

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]


#: ``--quick`` (run.py's pipeline check): a few steps, a short held-out horizon.
QUICK = {"optimizer": {"steps": 3}, "evaluation": {"n": 2, "horizon": 2.0}}


def compare(out: pathlib.Path, *, quick: bool = False, skip_tuning: bool = False) -> dict:
    """Tune (unless ``skip_tuning``), evaluate the three gain sets on one
    held-out set, write ``out/comparison.json`` and ``out/comparison.md``."""
    raw = tomllib.loads((HERE / "tune_1khz.toml").read_text())
    raw["scenario"] = str((HERE / raw["scenario"]).resolve())
    cfg = tune.load_config(tune._merge(raw, QUICK) if quick else raw)
    t0 = time.perf_counter()
    if not skip_tuning:
        tune.run(cfg, out)
    wall_tune = time.perf_counter() - t0
    report = json.loads((out / "evaluation.json").read_text())
    continuous = tomllib.loads((ROOT / "experiments/tune/results/paper_c29/tuned.toml").read_text())["gains"]
    ev = cfg.evaluation
    k_held = jax.random.PRNGKey(ev["seed"])
    held, keys = tune.draw_states(cfg, cfg.base.params, k_held, ev["n"]), tune.draw_keys(cfg, k_held, ev["n"])
    gains = cfg.base.params.gains.replace(**{k: float(v) for k, v in continuous.items()})
    t1 = time.perf_counter()
    cont = tune.evaluate_gains(cfg, gains, held, float(ev["horizon"]), keys)
    cont = {k: v for k, v in cont.items() if not k.startswith("_")}
    rows = {"paper": (report["paper_gains"], report["paper"]),
            "tuned for continuous time": (continuous, cont),
            "tuned for 1 kHz, noise, delay, loss": (report["tuned_gains"], report["tuned"])}
    res = {"held_out": {"n": ev["n"], "seed": ev["seed"], "horizon": ev["horizon"], "scenario": "examples/gentle_1khz.toml"},
           "training": {"steps": cfg.optimizer["steps"], "batch": cfg.optimizer["batch"], "horizon": cfg.horizon},
           "rows": {k: {"gains": g, "metrics": m} for k, (g, m) in rows.items()},
           "wall_s": {"tuning_and_its_evaluation": wall_tune, "continuous_gains_evaluation": time.perf_counter() - t1}}
    names = list(cfg.tune)
    fmt = lambda v: "—" if v is None else f"{v:.4g}"
    lines = [f"Held-out: {ev['n']} runs around `examples/gentle_1khz.toml` over {ev['horizon']:g} s (seed "
             f"{ev['seed']}: the same initial states, noise and losses for every row).", "",
             "| gains | " + " | ".join(names) + " | ISE mean | ISE max | peak torque | non-finite | settled < 1 cm |",
             "|---" * (len(names) + 6) + "|"]
    for k, (g, m) in rows.items():
        lines.append(f"| {k} | " + " | ".join(f"{g[n]:.4g}" for n in names) + f" | {fmt(m['ise_mean'])} | "
                     f"{fmt(m['ise_max'])} | {fmt(m['peak_torque_max'])} | {m['nonfinite_fraction']:.2f} | "
                     f"{m['settled_fraction']:.2f} |")
    res["table"] = "\n".join(lines)
    (out / "comparison.json").write_text(json.dumps(res, indent=2) + "\n")
    (out / "comparison.md").write_text(res["table"] + "\n")
    print(res["table"])
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=pathlib.Path, default=HERE / "results" / "tuned_1khz")
    ap.add_argument("--quick", action="store_true", help="3 steps, 2 held-out runs of 2 s (a pipeline check)")
    ap.add_argument("--skip-tuning", action="store_true", help="reuse DIR's tuning run (DIR/evaluation.json)")
    args = ap.parse_args()
    compare(args.out, quick=args.quick, skip_tuning=args.skip_tuning)
    return 0


if __name__ == "__main__":
    sys.exit(main())
