"""A robot from a URDF file (arm2r.urdf): its parameters and base set, Simulation
2's team of it tracking the leader (controller (29), the generic pipeline), the
run's page and animation.

    python examples/urdf_robot.py [--horizon T] [--rk4 DT] [--out DIR]     # --horizon 0: build and check only

The generic pipeline's adaptive rollout compiles for minutes on a small CPU
(6 min here, 2 cores shared), once per arm; the run itself takes seconds.
``--rk4 DT`` integrates with fixed RK4 steps of DT seconds instead, whose
program compiles in seconds (DT = 2.5e-5 is stable from Simulation 2's start).
"""

import argparse
import pathlib

import numpy as np

import jax  # noqa: E402
jax.config.update("jax_enable_x64", True)  # float64, mrmjax's default dtype (import mrmjax sets nothing)
import mrmjax
from mrmjax import cli
from mrmjax._animate import animate_run

HERE = pathlib.Path(__file__).parent
ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--horizon", type=float, default=5.0, help="seconds (default 5; 0 builds and checks only)")
ap.add_argument("--rk4", type=float, default=None, metavar="DT", help="fixed RK4 steps of DT s (default: adaptive)")
ap.add_argument("--out", default="out/examples/urdf_robot")
args = ap.parse_args()

# The model alone: a_k (the translations J depends on) and a_d (a base set of the inertial parameters).
arm = mrmjax.robots.from_urdf(HERE / "arm2r.urdf", "base", "hand")
a_k, a_d = (np.asarray(x) for x in arm.nominal_params())
print(f"{arm.n_q} joints, {arm.n_x}-D task; a_k = {dict(zip(arm.k_names, a_k.round(4).tolist()))}")
print(f"a_d: {arm.n_d} base parameters of {arm.n_pi}, led by {', '.join(arm.d_names)}")
print("joints and tool at q = (0.3, 1.2):", np.asarray(arm.joint_positions(np.array([0.3, 1.2]), a_k)).round(3).tolist())

# The same file as a scenario's robot; the controller starts from estimates 20 % off.
scenario = {"extends": "sim2", "name": "urdf_robot",
            "robot": {"model": "urdf", "file": str(HERE / "arm2r.urdf"), "base_link": "base", "tip_link": "hand"},
            "initial": {"ahat_k": (0.8 * a_k).tolist(), "ahat_d": (1.2 * a_d).tolist()}}
if args.horizon > 0:
    scenario["horizon"] = args.horizon
if args.rk4:
    scenario["integrator"] = {"method": "rk4", "dt": args.rk4}
lines, ok = cli.check_report(scenario)
print("\n".join(lines))
if args.horizon > 0:
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name, m = cli.run_scenario(scenario, out)
    cli.write_metrics(out, {name: m})
    sc, data = cli.load_run(out)
    print(animate_run(sc, data, out / f"{name}.gif"))
    print(f"open {out / 'index.html'}")
