"""The ``mrmjax`` command line: ``reproduce``, ``simulate``, ``animate``,
``check``, ``sweep``, ``report``, ``tune``.

Every command fails alike (:mod:`mrmjax._exit`): one line on stderr starting
with ``mrmjax:``, exit status 2 for bad input, 1 for a failed run, the
traceback only with ``mrmjax --debug COMMAND ...``."""

from __future__ import annotations

import json
import pathlib
import sys
import time

import numpy as np

#: The paper's scenarios' first figure numbers and (Simulation 1) graphs.
PAPER_FIGURES = {"sim1a": (3, "a"), "sim1b": (5, "b"), "sim2": (8, None), "sim3": (13, None)}
#: The scenarios ``reproduce`` also animates (``NAME.gif``).
ANIMATED = ("sim2", "sim3")


def simulate_scenario(sc) -> tuple[dict, object, float]:
    """Simulate a loaded scenario: ``(data, health, wall seconds)``, ``data`` the
    ``.npz`` fields (``t`` and :func:`mrmjax.default_save`'s)."""
    import jax

    import mrmjax

    t0 = time.perf_counter()
    sol = mrmjax.simulate(sc.params, sc.state0, sc.horizon, save_every=sc.save_every, integrator=sc.integrator)
    jax.block_until_ready(sol)
    wall = time.perf_counter() - t0
    return {"t": np.asarray(sol.ts)} | {k: np.asarray(v) for k, v in sol.ys.items()}, sol.health, wall


def _load(source, dtype_name: str = "float64", horizon: float | None = None, memory_budget=None):
    import jax.numpy as jnp

    import mrmjax

    dtype = {"float64": jnp.float64, "float32": jnp.float32}[dtype_name]
    return mrmjax.load_scenario(source, dtype=dtype, overrides={"horizon": horizon} if horizon else None,
                                memory_budget=memory_budget)


def _config_json(sc) -> dict:
    """The scenario's merged configuration, its name set and a robot file's
    path absolute, so that :func:`load_run` rebuilds it from anywhere."""
    cfg = {**sc.config, "name": sc.name}
    # a path on this machine, made absolute; a name that is not a file here (robot-data:...) as it is
    if "file" in cfg.get("robot", {}) and pathlib.Path(cfg["robot"]["file"]).is_file():
        cfg["robot"] = {**cfg["robot"], "file": str(pathlib.Path(cfg["robot"]["file"]).resolve())}
    return cfg


def run_scenario(source, out: pathlib.Path, *, dtype_name: str = "float64", horizon: float | None = None,
                 figures: bool = True, quiet: bool = False, fps: float | None = None,
                 memory_budget=None) -> tuple[str, dict]:
    """Simulate one scenario; write ``NAME.npz``, ``NAME.scenario.json``, its
    figures (and ``NAME.gif`` at ``fps`` frames/s if given); return ``(NAME, metrics)``.
    ``memory_budget``: as :func:`mrmjax.load_scenario`'s."""
    from mrmjax import _plots
    from mrmjax.quantity import scenario_metrics

    sc = _load(source, dtype_name, horizon, memory_budget)
    out.mkdir(parents=True, exist_ok=True)  # after the checks: bad input leaves nothing behind
    data, h, wall = simulate_scenario(sc)
    np.savez_compressed(out / f"{sc.name}.npz", **data, health_min_w=np.asarray(h.min_w),
                        health_damping_active=np.asarray(h.damping_active), health_nonfinite=np.asarray(h.nonfinite),
                        health_peak_torque=np.asarray(h.peak_torque))
    (out / f"{sc.name}.scenario.json").write_text(json.dumps(_config_json(sc), indent=1) + "\n")
    law = sc.params.law
    m = scenario_metrics(data["t"], data, h, sc.horizon, plant=law.drives)
    m["wall_s"] = round(wall, 3)
    m["controller"] = law.name
    m["law"] = law.label
    m["drives"] = law.drives
    if sc.params.tau_max is not None:  # [implementation] tau_max: the fraction of the horizon saturated, per agent
        m["saturated_fraction"] = [round(float(v), 6) for v in np.asarray(h.saturated)]
    if figures:
        first, graph = PAPER_FIGURES.get(sc.name, (None, None))
        if not law.drives:
            m["figures"] = _plots.observer_figures(sc.name, data, out, graph or sc.name, first or 3)
        else:
            m["figures"] = _plots.controller_figures(sc.name, data, out, law.label, first or 8)
    if fps:
        from mrmjax._animate import animate_run

        m["animation"] = pathlib.Path(animate_run(sc, data, out / f"{sc.name}.gif", fps=fps)["file"]).name
    if not quiet:
        e = m["tracking_error"]["end"] if law.drives else m["observer_error"]["end"]
        what = "tracking" if law.drives else "observer"
        shown = "nan" if e is None else f"{e:.3g}"
        print(f"{sc.name:>6}: {sc.horizon:g} s in {wall:.1f} s (compile included), {m['accepted_steps']} steps, "
              f"{what} error at end {shown}, non-finite {m['nonfinite']}, damping active {m['damping_active']}")
    return sc.name, m


def write_metrics(out: pathlib.Path, metrics: dict) -> None:
    """``metrics.json`` and the folder's page, ``index.html``."""
    from mrmjax._report_html import simulation_page

    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    simulation_page(out, metrics)


def cmd_reproduce(args) -> int:
    import mrmjax

    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    metrics = dict(run_scenario(name, out, dtype_name=args.dtype, fps=args.fps if name in ANIMATED else None,
                                memory_budget=args.memory_budget) for name in mrmjax.BUILTIN)
    write_metrics(out, metrics)
    print(f"wrote {out}/metrics.json, index.html, {len(mrmjax.BUILTIN)} .npz files, "
          f"{sum(len(m.get('figures', [])) for m in metrics.values())} figures and "
          f"{', '.join(m['animation'] for m in metrics.values() if 'animation' in m)}")
    return 0


def cmd_simulate(args) -> int:
    out = pathlib.Path(args.out)
    name, m = run_scenario(args.scenario, out, dtype_name=args.dtype, horizon=args.horizon, figures=not args.no_figures,
                           memory_budget=args.memory_budget)
    write_metrics(out, {name: m})
    return 0


def load_run(run_dir, name: str | None = None):
    """``(scenario, data)`` of a ``simulate``/``reproduce`` folder: ``NAME.npz``
    and the ``NAME.scenario.json`` beside it (``name`` picks one of several)."""
    from mrmjax._animate import AnimationError

    run_dir = pathlib.Path(run_dir)
    names = sorted(p.name[:-len(".scenario.json")] for p in run_dir.glob("*.scenario.json")
                   if (run_dir / (p.name[:-len(".scenario.json")] + ".npz")).is_file())
    if name is None and len(names) != 1:
        found = f"holds {', '.join(names)}: pick one with --name" if names else (
            "holds no NAME.npz with its NAME.scenario.json (folders written before this version lack the "
            "latter: simulate again)")
        raise AnimationError(f"{run_dir} {found}")
    name = names[0] if name is None else name
    if name not in names:
        raise AnimationError(f"{run_dir} has no {name}.npz with {name}.scenario.json; it holds {', '.join(names)}")
    cfg = json.loads((run_dir / f"{name}.scenario.json").read_text())
    with np.load(run_dir / f"{name}.npz") as z:
        data = {k: z[k] for k in z.files}
    return _load(cfg), data


def cmd_animate(args) -> int:
    from mrmjax._animate import AnimationError, animate_run, check_output

    out = check_output(args.out)
    if args.fps <= 0:
        raise AnimationError(f"--fps {args.fps}: frames per second must be > 0")
    if pathlib.Path(args.source).is_dir():
        if args.horizon is not None:
            raise AnimationError("--horizon applies to a scenario, not to a run folder (it is already simulated)")
        sc, data = load_run(args.source, args.name)
    else:
        sc = _load(args.source, horizon=args.horizon, memory_budget=args.memory_budget)
        data, _, wall = simulate_scenario(sc)
        print(f"simulated {sc.name} ({sc.horizon:g} s) in {wall:.1f} s (compile included)")
    r = animate_run(sc, data, out, fps=args.fps, dpi=args.dpi)
    print(f"wrote {r['file']}: {r['frames']} frames at {args.fps:g}/s, rendered in {r['seconds']:.1f} s")
    return 0


def check_report(source, memory_budget=None) -> tuple[list[str], bool]:
    """Lemma 2 and Lemma 3's conditions with their numbers, for each graph the
    scenario uses; ``(lines, all_ok)``. A directed graph is outside the
    paper's theory: its lines say so and report ``min Re λ(H)``, and it is
    not ok. The scenario's law's gains are listed first; Lemma 3 bounds the
    observer (8)'s ``k1, k2, k3`` (:data:`mrmjax.laws.LEMMA3_GAINS`), and a law without
    them is reported outside it."""
    import mrmjax
    from mrmjax.laws import LEMMA3_GAINS

    # Load even an indefinite H, so that Lemma 2's failure is reported with its number.
    sc = mrmjax.load_scenario(source, overrides={"graph": {"allow_indefinite_h": True}}, memory_budget=memory_budget)
    p, g = sc.params, sc.params.gains
    law = p.law
    lines, ok = [f"scenario {sc.name}: N = {p.n_agents}, controller {p.controller}, horizon {sc.horizon:g} s",
                 f"gains of {law.name}: " + ", ".join(f"{k} = {float(g[k]):g}" for k in law.gain_names)], True
    lemma3 = all(k in g for k in LEMMA3_GAINS)
    if lemma3:
        k1, k2, k3 = (float(g[k]) for k in LEMMA3_GAINS)
        c1, c2 = mrmjax.observer_bounds(p.leader, k1, sc.horizon)
        cond1 = k3 > c1 + c2
        ok &= cond1
        lines.append(f"[{'ok' if cond1 else 'FAIL'}] Lemma 3: k3 > c1 + c2: k3 = {k3:g}, c1 = sup‖φ_d‖ = {c1:.6g}, "
                     f"c2 = sup‖φ̇_d‖ = {c2:.6g}, c1 + c2 = {c1 + c2:.6g} (leader {type(p.leader).__name__} in "
                     f"{p.robot.n_x}-D, sup over [0, {sc.horizon:g}] s)")
        if not cond1:
            lines.append(f"       mend: raise gains.k3 above {c1 + c2:.4g} (or slow the leader: c1, c2 grow with k1 "
                         "and the leader's 2nd to 4th derivatives)")
    else:
        ok = False
        lines.append(f"[n/a] Lemma 3 bounds the observer (8)'s gains {', '.join(LEMMA3_GAINS)}, which {law.name} "
                     "does not have: no guarantee of the paper applies to its estimator")
    if p.sampling is not None:
        ok = False
        smp = p.sampling
        net = [f"delays up to {int(np.max(np.asarray(smp.delay)))} samples" if smp.delay is not None else "no delay",
               f"loss up to {float(np.max(np.asarray(smp.loss))):g}" if smp.loss is not None else "no loss"]
        sensed = [k.removeprefix("noise_") for k in ("noise_q", "noise_dq", "noise_X", "noise_dX")
                  if getattr(smp, k) is not None]
        lines.append(f"[n/a] sampled controller: T_s = {smp.period:g} s, {smp.substeps} plant sub-steps, {', '.join(net)}, "
                     f"noise on {', '.join(sensed) or 'nothing'}. The paper's proofs are for the continuous-time laws on "
                     "perfect communication: no guarantee applies to the sampled system")
    graphs = _distinct_graphs(p.graph)
    if len(graphs) > 1 or hasattr(p.graph, "times"):
        ok = False
        lines.append(f"[n/a] switching graph: {len(graphs)} distinct graphs, {np.size(p.graph.times)} switches. The paper's "
                     "proofs are for one fixed graph: no guarantee applies to the switched system, even where every "
                     "graph below meets the conditions")
    for i, (a, b, t) in enumerate(graphs):
        label = f"graph {i + 1} of {len(graphs)} (first in force at t = {t:g} s)" if len(graphs) > 1 else "graph"
        mre = mrmjax.min_real_eig_h(a, b)
        if not mrmjax.is_symmetric(a):
            ok = False
            missing = mrmjax.unreached(a, b)
            reach = (f"agents {', '.join(str(j + 1) for j in missing)} not reached from the leader" if missing
                     else "every agent reached from the leader by a directed path")
            lines.append(f"[n/a] {label}: directed, {reach}, min Re λ(H) = {mre:.6g}. Lemma 2 and Lemma 3 need an "
                         "undirected connected graph: no guarantee of the paper applies")
            continue
        h = np.asarray(mrmjax.h_matrix(mrmjax.Graph(a, b)))
        eig = np.linalg.eigvalsh(h)
        lam = float(eig[0])
        lemma2 = lam > 1e-12
        ok &= lemma2
        lines.append(f"[{'ok' if lemma2 else 'FAIL'}] {label}: undirected; Lemma 2: H = L + diag(b) positive definite, "
                     f"λmin(H) = {lam:.6g} = min Re λ(H) (eigenvalues {np.array2string(eig, precision=4)})")
        if not lemma2:
            lines.append("       mend: connect the graph and give at least one agent leader access")
        if not lemma3:
            continue
        bound = 4 * k2 * lam
        cond2 = k1 < bound
        ok &= cond2
        lines.append(f"[{'ok' if cond2 else 'FAIL'}] {label}: Lemma 3: k1 < 4 k2 λmin(H): k1 = {k1:g}, "
                     f"4 k2 λmin(H) = {bound:.6g}")
        if not cond2:
            need = k1 / (4 * lam) if lam > 0 else float("inf")
            lines.append(f"       mend: lower gains.k1 below {bound:.4g}, or raise gains.k2 above {need:.4g}, "
                         "or add edges / leader links to raise λmin(H)")
    lines.append("These are sufficient conditions: a scenario that fails them may still converge.")
    return lines, ok


def _distinct_graphs(graph) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """``(A, b, first time in force)`` of each distinct graph a scenario uses."""
    if not hasattr(graph, "times"):
        return [(np.asarray(graph.adjacency), np.asarray(graph.leader_access), 0.0)]
    out, seen = [], set()
    for a, b, t in zip(np.asarray(graph.adjacency), np.asarray(graph.leader_access), [0.0, *np.asarray(graph.times)]):
        key = (a.tobytes(), b.tobytes())
        if key not in seen:
            seen.add(key)
            out.append((a, b, float(t)))
    return out


def cmd_check(args) -> int:
    lines, ok = check_report(args.scenario, args.memory_budget)
    print("\n".join(lines))
    return 0 if ok else 1


def _delegate(module: str, func: str, argv: list[str], debug: bool) -> int:
    import importlib

    try:
        mod = importlib.import_module(module)
    except ImportError as err:
        print(f"mrmjax: {module} is not available in this build ({err})", file=sys.stderr)
        return 2
    return getattr(mod, func)(argv, debug=debug) or 0


def add_budget_flag(parser) -> None:
    """``--memory-budget SIZE`` (:func:`mrmjax._budget.memory_budget`)."""
    parser.add_argument("--memory-budget", default=None, metavar="SIZE",
                        help="refuse a run estimated to hold more, before compiling: bytes or a size such as 2GiB, "
                             "500MB (default: $MRMJAX_MEMORY_BUDGET, else half the available memory)")


def main(argv: list[str] | None = None) -> int:
    """``mrmjax [--debug] COMMAND ...``: the command's exit status (:mod:`mrmjax._exit`)."""
    from mrmjax._exit import ArgumentParser, run

    argv = list(sys.argv[1:] if argv is None else argv)
    debug = False
    while argv and argv[0] == "--debug":
        debug = True
        argv.pop(0)
    if argv and argv[0] in ("sweep", "report"):
        return _delegate("mrmjax.sweep", f"{argv[0]}_main", argv[1:], debug)
    if argv and argv[0] == "tune":
        return _delegate("mrmjax.tune", "tune_main", argv[1:], debug)
    command = argv[0] if argv and not argv[0].startswith("-") else ""
    return run(command, lambda: _main(argv, ArgumentParser), debug=debug)


def _main(argv: list[str], parser_class) -> int:
    ap = parser_class(prog="mrmjax", description=__doc__)
    ap.add_argument("--debug", action="store_true", help="on an error, print the traceback (give it before COMMAND)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("reproduce", help="run the paper's four scenarios and write figures, metrics.json, .npz")
    r.add_argument("--out", default="out/reproduce")
    r.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    r.add_argument("--fps", type=float, default=25.0, help=f"frames per second of {', '.join(ANIMATED)}.gif")
    add_budget_flag(r)
    r.set_defaults(fn=cmd_reproduce)
    s = sub.add_parser("simulate", help="simulate one scenario (embedded name or TOML file)")
    s.add_argument("scenario")
    s.add_argument("--out", required=True)
    s.add_argument("--dtype", choices=("float64", "float32"), default="float64")
    s.add_argument("--horizon", type=float, default=None, help="override the scenario's horizon [s]")
    s.add_argument("--no-figures", action="store_true")
    add_budget_flag(s)
    s.set_defaults(fn=cmd_simulate)
    a = sub.add_parser("animate", help="animate the team (arms, leader's path, trails) as a GIF or MP4")
    a.add_argument("source", metavar="RUN_DIR_OR_SCENARIO",
                   help="a folder written by simulate/reproduce, or a scenario (embedded name or TOML) to simulate")
    a.add_argument("--out", required=True, help="FILE.gif (Pillow) or FILE.mp4 (needs ffmpeg)")
    a.add_argument("--name", default=None, help="which scenario of a folder holding several (reproduce's)")
    a.add_argument("--horizon", type=float, default=None, help="override a scenario's horizon [s]")
    a.add_argument("--fps", type=float, default=25.0)
    a.add_argument("--dpi", type=int, default=80, help="resolution (the figure is 5.2 in square)")
    add_budget_flag(a)
    a.set_defaults(fn=cmd_animate)
    c = sub.add_parser("check", help="Lemma 2 and Lemma 3's conditions for a scenario")
    c.add_argument("scenario")
    add_budget_flag(c)
    c.set_defaults(fn=cmd_check)
    sub.add_parser("sweep", help="Monte Carlo sweep: mrmjax sweep SWEEP.toml --out DIR [--resume] [--cpu-devices N] "
                   "[--memory-budget SIZE] [--coordinator HOST:PORT --num-processes N --process-id I]")
    sub.add_parser("report", help="plots and summary of a sweep: mrmjax report DIR")
    sub.add_parser("tune", help="gain tuning with optax: mrmjax tune TUNE.toml --out DIR [--resume] "
                   "[--memory-budget SIZE]")
    args = ap.parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":
    sys.exit(main())
