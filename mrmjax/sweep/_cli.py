"""``mrmjax sweep SWEEP.toml --out DIR [--resume] [--cpu-devices N]
[--coordinator HOST:PORT --num-processes N --process-id I]`` and ``mrmjax report DIR``.

Both take ``argv`` (the words after the subcommand) and return an exit status;
errors in the sweep file are reported as one line naming the entry, before
anything compiles. matplotlib is imported only by ``report``.
"""

from __future__ import annotations

import json
import os
import pathlib

import numpy as np

from mrmjax._exit import ArgumentParser, run
from mrmjax.sweep import _store
from mrmjax.sweep._config import SweepError, parse_sweep
from mrmjax.sweep._stats import healthy, summary


#: ``jax.distributed.initialize`` arguments: flag, environment variable, meaning.
DISTRIBUTED_FLAGS = (
    ("--coordinator", "MRMJAX_COORDINATOR", "HOST:PORT",
     "address of process 0's coordinator service (every process gives the same)"),
    ("--num-processes", "MRMJAX_NUM_PROCESSES", "N", "how many processes take part"),
    ("--process-id", "MRMJAX_PROCESS_ID", "I", "this process's rank, 0 .. N-1 (process 0 writes the results)"),
)


def _distributed_args(args) -> dict | None:
    """The ``jax.distributed.initialize`` keywords the flags and environment
    ask for, or None for a one-process run. A value not given (None) is left to
    JAX, which detects it on SLURM and Open MPI (``JAX_COORDINATOR_ADDRESS``
    also names the coordinator)."""
    kw = {"coordinator_address": args.coordinator, "num_processes": args.num_processes, "process_id": args.process_id}
    for (_, env, _, _), key in zip(DISTRIBUTED_FLAGS, kw):
        if kw[key] is None and os.environ.get(env, "") != "":
            kw[key] = os.environ[env]
    for flag, key in (("--num-processes", "num_processes"), ("--process-id", "process_id")):
        if isinstance(kw[key], str):
            try:
                kw[key] = int(kw[key])
            except ValueError:
                raise SweepError(f"{flag} (or MRMJAX_{key.upper()}) must be an integer, got {kw[key]!r}") from None
    if not (args.distributed or os.environ.get("MRMJAX_DISTRIBUTED") == "1"
            or any(v is not None for v in kw.values())):
        return None
    n, i = kw["num_processes"], kw["process_id"]
    if n is not None and n < 1:
        raise SweepError(f"--num-processes must be >= 1, got {n}")
    if i is not None and (i < 0 or (n is not None and i >= n)):
        raise SweepError(f"--process-id must be in 0 .. N-1 (--num-processes N = {n}), got {i}")
    return kw


def sweep_main(argv: list[str], *, debug: bool = False) -> int:
    """``mrmjax sweep SWEEP.toml --out DIR [--resume] [--quiet] [--cpu-devices N]
    [--memory-budget SIZE] [--distributed] [--coordinator HOST:PORT] [--num-processes N] [--process-id I]``;
    its exit status, a failure reported as one line (:mod:`mrmjax._exit`; ``debug``: with the traceback).

    With any of the last four (or ``MRMJAX_COORDINATOR``,
    ``MRMJAX_NUM_PROCESSES``, ``MRMJAX_PROCESS_ID``, ``MRMJAX_DISTRIBUTED=1``,
    or ``distributed = true`` in the file), ``jax.distributed.initialize`` is
    called first and the batch is sharded over every process's devices;
    process 0 reads and writes ``--out``, which the others never touch."""
    return run("sweep", lambda: _sweep(argv), debug=debug, errors=(SweepError,))


def _sweep(argv: list[str]) -> int:
    ap = ArgumentParser(prog="mrmjax sweep", description="Run a Monte Carlo sweep of scenarios.")
    ap.add_argument("sweep", help="the sweep file (TOML)")
    ap.add_argument("--out", required=True, help="result directory (chunks, manifest.json, summary.json)")
    ap.add_argument("--resume", action="store_true", help="continue from the last complete chunk in --out")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    ap.add_argument("--cpu-devices", type=int, default=None, metavar="N",
                    help="split the CPU into N XLA devices, the batch sharded over them (XLA runs each on its "
                         "own thread: N = the number of cores uses the whole CPU; results are the same bits)")
    ap.add_argument("--distributed", action="store_true",
                    help="run as one process of several (jax.distributed); what the flags below leave out is "
                         "detected from SLURM or Open MPI")
    for flag, env, metavar, text in DISTRIBUTED_FLAGS:
        ap.add_argument(flag, default=None, metavar=metavar, type=int if metavar in ("N", "I") else str,
                        help=f"{text} (default: ${env})")
    ap.add_argument("--memory-budget", default=None, metavar="SIZE",
                    help="refuse a sweep estimated to hold more, before compiling: bytes or a size such as 2GiB "
                         "(default: $MRMJAX_MEMORY_BUDGET, else half the available memory)")
    args = ap.parse_args(argv)
    if args.cpu_devices is not None and args.cpu_devices < 1:
        raise SweepError(f"--cpu-devices must be >= 1, got {args.cpu_devices}")
    dist = _distributed_args(args)
    if args.cpu_devices is not None:
        import jax
        try:
            jax.config.update("jax_num_cpu_devices", args.cpu_devices)  # before any device is touched
        except RuntimeError as err:  # the backend was initialised by the caller (sweep_main from Python)
            raise SweepError(f"--cpu-devices {args.cpu_devices}: {err}; pass it before JAX touches a device "
                             "(from the command line, or jax.config.update('jax_num_cpu_devices', N) first)") from None
    spec = parse_sweep(args.sweep, memory_budget=args.memory_budget, devices=args.cpu_devices or 1)
    if dist is None and spec["distributed"]:
        dist = {"coordinator_address": None, "num_processes": None, "process_id": None}
    if dist is not None:
        import jax
        try:
            jax.distributed.initialize(**dist)  # before any device is touched
        except (RuntimeError, ValueError) as err:
            raise SweepError(f"jax.distributed.initialize({', '.join(f'{k}={v!r}' for k, v in dist.items())}): "
                             f"{err}") from None
    from mrmjax.sweep._run import run_sweep
    body = run_sweep(spec, args.out, resume=args.resume, progress=not args.quiet)
    if "n_complete" not in body:  # not process 0 of a multi-host run
        return 0
    write_index(pathlib.Path(args.out))
    t = body["timing"]
    fe, st = body["final_error"], body["settling_time"]
    fmt = lambda v: "n/a" if v is None else f"{v:.4g}"
    print(f"{body['n_complete']}/{body['n_scenarios']} scenarios; {body['n_nonfinite']} non-finite, "
          f"{body['n_diverged']} diverged, {body['n_settled']} settled; final error median {fmt(fe['median'])} "
          f"p95 {fmt(fe['p95'])}; settling time median {fmt(st['median'])} s; wall {t['wall_seconds']:.1f} s "
          f"(compile {t['compile_seconds']:.1f} s), {t['agent_steps_per_second']:.3g} agent-steps/s")
    return 0


def _binned(x, y, ok, bins, stat=np.mean):
    """``stat`` of ``y`` over ``ok`` entries in each bin of ``x``: (centres, values, counts)."""
    centres, means, counts = [], [], []
    for lo, hi in zip(bins[:-1], bins[1:]):
        sel = ok & (x >= lo) & (x < hi) if hi != bins[-1] else ok & (x >= lo) & (x <= hi)
        if sel.any():
            centres.append(float(np.mean(x[sel])))
            means.append(float(stat(y[sel])))
            counts.append(int(sel.sum()))
    return np.asarray(centres), np.asarray(means), np.asarray(counts)


def table_rows(body: dict) -> list[list]:
    """The summary's rows (overall, then per team size), columns
    :data:`mrmjax._report_html.TABLE_HEADER`."""
    fmt = lambda v: "–" if v is None else f"{v:.4g}"
    rows = []
    for name, b in [("all", body)] + [(f"N = {n}", b) for n, b in body.get("by_n_agents", {}).items()]:
        fe, st = b["final_error"], b["settling_time"]
        rows.append([name, b.get("n", b.get("n_complete")), b["n_nonfinite"], b["n_diverged"], b["n_settled"],
                     f"{fmt(fe['mean'])} / {fmt(fe['median'])} / {fmt(fe['p95'])}",
                     f"{fmt(st['mean'])} / {fmt(st['median'])} / {fmt(st['p95'])}"])
    return rows


def table(body: dict) -> str:
    """The summary as a Markdown table (overall, then per team size)."""
    from mrmjax._report_html import TABLE_HEADER

    lines = ["| " + " | ".join(TABLE_HEADER) + " |", "|" + "---|" * len(TABLE_HEADER)]
    return "\n".join(lines + ["| " + " | ".join(str(v) for v in row) + " |" for row in table_rows(body)])


def write_index(out: pathlib.Path) -> pathlib.Path | None:
    """``out/index.html`` from the manifest, ``summary.json`` and any
    ``plots/*.png``; None while there is no summary yet."""
    from mrmjax._report_html import sweep_page

    manifest, summary_file = _store.read_manifest(out), out / "summary.json"
    if manifest is None or not summary_file.is_file():
        return None
    body = json.loads(summary_file.read_text())
    plot_files = [out / "plots" / f for f in PLOTS if (out / "plots" / f).is_file()]
    return sweep_page(out, manifest, body, table_rows(body), plot_files, gain_rows(manifest["config"]))


def gain_rows(config: dict) -> list[list]:
    """``[name, low, high]`` of each gain of the sweep's law (its names from
    the law, :attr:`mrmjax.laws.Law.gain_names`; its values from the merged
    configuration, a fixed gain with ``low == high``)."""
    from mrmjax.laws import DEFAULT_CONTROLLER, LawError, resolve

    try:
        law = resolve(config.get("controller", DEFAULT_CONTROLLER), observer=config.get("observer", {}).get("name"))
    except LawError:  # a manifest of a law this build does not know: its configuration still shows the gains
        return []
    names, values = law.gain_names, {**law.default_gains, **config.get("gains", {})}
    rows = []
    for k in names:
        v = values.get(k)
        lo, hi = (v, v) if not isinstance(v, list) else v
        rows.append([k, lo, hi])
    return rows


#: What :func:`plots` writes, in order.
PLOTS = ("distributions.png", "against_graph.png", "by_family.png")


def plots(cols: dict, out: pathlib.Path, threshold: float, families: list[str]) -> list[pathlib.Path]:
    """Distributions of settling time and final error; success rate (settled
    below the threshold), settling time and final error against λmin(H), the
    number of leader-connected agents and N; success rate per graph family.
    Non-finite and diverged scenarios are left out of every panel."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    ok = healthy(cols)
    settled = ok & np.isfinite(cols["settling_time"])
    written = []

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    fe = cols["final_error"][ok]
    if fe.size:
        ax[0].hist(np.log10(np.maximum(fe, 1e-12)), bins=40)
    ax[0].axvline(np.log10(threshold), color="k", ls="--", lw=1, label=f"threshold {threshold:g}")
    ax[0].set(xlabel="log10 final tracking error (m), worst agent", ylabel="scenarios", title="final error")
    ax[0].legend()
    if settled.any():
        ax[1].hist(cols["settling_time"][settled], bins=40)
    ax[1].set(xlabel=f"settling time to {threshold:g} m (s)", ylabel="scenarios",
              title=f"settling time ({int(settled.sum())}/{int(ok.sum())} settled)")
    fig.tight_layout()
    written.append(out / PLOTS[0])
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    lam = cols["lambda_min_h"]
    against = [("lambda_min_h", "λmin(H)", lam, np.quantile(lam, np.linspace(0, 1, 11)) if lam.size else [0, 1]),
               ("n_leader", "leader-connected agents", cols["n_leader"].astype(float),
                np.arange(cols["n_leader"].min(), cols["n_leader"].max() + 2) - 0.5),
               ("n_agents", "team size N", cols["n_agents"].astype(float),
                np.arange(cols["n_agents"].min(), cols["n_agents"].max() + 2) - 0.5)]
    fig, axes = plt.subplots(3, 3, figsize=(13, 9.5))
    for j, (key, label, x, bins) in enumerate(against):
        bins = np.unique(np.asarray(bins, float))
        if bins.size < 2:
            bins = np.array([bins[0] - 0.5, bins[0] + 0.5])
        c, rate, cnt = _binned(x, settled.astype(float), ok, bins)
        axes[0, j].plot(c, rate, "o-")
        axes[0, j].set(xlabel=label, ylabel=f"fraction settled below {threshold:g} m", ylim=(-0.02, 1.02))
        c, st, cnt = _binned(x, cols["settling_time"], settled, bins)
        axes[1, j].plot(c, st, "o-")
        axes[1, j].set(xlabel=label, ylabel="mean settling time of settled (s)")
        axes[1, j].scatter(x[settled], cols["settling_time"][settled], s=3, alpha=0.25, color="gray")
        c, fe, cnt = _binned(x, cols["final_error"], ok, bins, stat=np.median)
        axes[2, j].scatter(x[ok], cols["final_error"][ok], s=3, alpha=0.25, color="gray")
        axes[2, j].plot(c, fe, "o-")
        axes[2, j].set(xlabel=label, ylabel="final tracking error (m), median", yscale="log")
    fig.tight_layout()
    written.append(out / PLOTS[1])
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)

    fam = cols["family"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    names, rates = [], []
    for i, f in enumerate(families):
        sel = ok & (fam == i)
        if sel.any():
            names.append(f)
            rates.append(float(settled[sel].mean()))
    ax.bar(names, rates)
    ax.set(ylabel=f"fraction settled below {threshold:g} m", title="by graph family", ylim=(0, 1))
    fig.tight_layout()
    written.append(out / PLOTS[2])
    fig.savefig(written[-1], dpi=120)
    plt.close(fig)
    return written


def report_main(argv: list[str], *, debug: bool = False) -> int:
    """``mrmjax report DIR [--no-plots]``: DIR/summary.json, DIR/summary.md
    (also printed), DIR/plots/*.png and DIR/index.html from the complete chunks in DIR;
    its exit status, a failure reported as one line (:mod:`mrmjax._exit`)."""
    return run("report", lambda: _report(argv), debug=debug, errors=(SweepError,))


def _report(argv: list[str]) -> int:
    ap = ArgumentParser(prog="mrmjax report", description="Summarise and plot a sweep directory.")
    ap.add_argument("dir", help="a directory written by `mrmjax sweep`")
    ap.add_argument("--no-plots", action="store_true", help="write the summary only")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.dir)
    manifest = _store.read_manifest(out)
    if manifest is None:
        raise SweepError(f"{out} holds no sweep ({_store.MANIFEST} is missing)")
    cols = _store.load_columns(out)
    body = summary(cols, manifest["n_scenarios"])
    old = out / "summary.json"
    if old.is_file():
        prev = json.loads(old.read_text())
        if "timing" in prev:
            body["timing"] = prev["timing"]
    _store.atomic_write_bytes(old, json.dumps(body, indent=1).encode())
    text = f"# Sweep `{manifest['config']['name']}`: {body['n_complete']}/{body['n_scenarios']} scenarios\n\n" + (
        table(body) if cols else "no complete chunk yet") + "\n"
    _store.atomic_write_bytes(out / "summary.md", text.encode())
    print(text)
    if cols and not args.no_plots:
        for p in plots(cols, out / "plots", manifest["config"]["settle_threshold"],
                       manifest["config"]["graph"]["families"]):
            print(f"wrote {p}")
    print(f"wrote {write_index(out)}")
    return 0


__all__ = ["sweep_main", "report_main", "table", "table_rows", "gain_rows", "plots", "write_index"]
