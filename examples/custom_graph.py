"""A scenario with a custom communication graph (custom_graph.toml): Lemma 2
and 3's conditions, the run, its page and its animation.

    python examples/custom_graph.py [--horizon T] [--out DIR]
"""

import argparse
import pathlib

import jax  # noqa: E402
jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
from mrmjax import cli
from mrmjax._animate import animate_run

HERE = pathlib.Path(__file__).parent
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--horizon", type=float, default=None, help="seconds (default: the file's, 10 s)")
ap.add_argument("--out", default="out/examples/custom_graph")
args = ap.parse_args()

scenario = HERE / "custom_graph.toml"
lines, ok = cli.check_report(scenario)  # sufficient conditions, with their numbers
print("\n".join(lines))

out = pathlib.Path(args.out)
out.mkdir(parents=True, exist_ok=True)
name, m = cli.run_scenario(scenario, out, horizon=args.horizon)
cli.write_metrics(out, {name: m})
sc, data = cli.load_run(out)  # what `mrmjax animate DIR` reads back
print(animate_run(sc, data, out / f"{name}.gif"))
print(f"tracking error at the end: {m['tracking_error']['end']:.3g} m; open {out / 'index.html'}")
