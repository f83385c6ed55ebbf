"""Running a sweep: the chunk plan, the loop over chunks, progress and resume."""

from __future__ import annotations

import json
import pathlib
import sys
import time
from typing import Callable

import jax
import numpy as np

from mrmjax.sweep import _store
from mrmjax.sweep._config import SweepError, SweepSpec
from mrmjax.sweep._program import SUMMARY_FIELDS, program, steps_per_scenario, trajectory_program
from mrmjax.sweep._sample import Draw, draw_scenarios
from mrmjax.sweep._stats import summary


def plan(spec: SweepSpec) -> list[dict]:
    """The chunks of a sweep, in order: one group of ``per_size`` scenarios per
    team size, cut into ``chunk_size`` pieces. Scenario indices are global."""
    out = []
    for g, n in enumerate(spec.sizes):
        lo = g * spec.per_size
        for k, start in enumerate(range(lo, lo + spec.per_size, spec.chunk_size)):
            stop = min(start + spec.chunk_size, lo + spec.per_size)
            out.append({"name": f"n{n:02d}_{k:05d}", "n_agents": n, "start": start, "stop": stop})
    return out


def _columns(d: Draw, res: dict, n: int, indices: np.ndarray, keep: int) -> dict:
    """One chunk's arrays: the summaries, then the scenario's own parameters."""
    cut = lambda a: np.asarray(a)[:keep]
    cols = {"index": indices[:keep].astype(np.int64), "n_agents": np.full(keep, n, np.int64)}
    cols.update({k: cut(res[k]) for k in SUMMARY_FIELDS})
    for f in ("adjacency", "leader_access", "family"):
        cols[f] = cut(getattr(d, f))
    cols.update({k: cut(v) for k, v in d.body.items()})  # l1, l2, m1, m2 (the planar arm) or mass_scale
    for f in ("a_k", "a_d", "q", "qd", "vhat", "ahat_k", "ahat_d"):
        cols[f] = cut(getattr(d, f))
    cols.update({f"gain_{k}": cut(v) for k, v in d.gains.items()})
    cols.update({k: cut(v) for k, v in d.implementation.items()})  # impl_control_period, impl_delay, ...
    cols.update({f"sequence_{k}": cut(v) for k, v in d.sequence.items()})  # graph.sequence: the graphs after the first
    return cols


def _trajectories(spec: SweepSpec, d: Draw, n: int, indices: np.ndarray, keep: int) -> dict:
    """``traj_index`` and ``traj_<field>`` for the chunk's scenarios listed in
    ``trajectories.indices`` (empty when there are none)."""
    wanted = set(spec["trajectories"]["indices"])
    rows = [j for j in range(keep) if int(indices[j]) in wanted]
    if not rows:
        return {}
    fn = trajectory_program(spec, n)
    runs = [jax.tree.map(np.asarray, fn(jax.tree.map(lambda a, j=j: a[j], d))) for j in rows]
    out = {"traj_index": indices[rows].astype(np.int64)}
    out.update({f"traj_{k}": np.stack([r[k] for r in runs]) for k in runs[0]})
    return out


class Progress:
    """A one-line progress report on stderr: scenarios/s, agent-steps/s, ETA.

    Rates count run time only (compilation is reported apart)."""

    def __init__(self, total: int, done: int, stream=None, enabled: bool = True):
        self.total, self.done, self.stream, self.enabled = total, done, stream or sys.stderr, enabled
        self.run_seconds, self.scenarios, self.agent_steps = 0.0, 0, 0

    def update(self, n_scen: int, agent_steps: int, seconds: float, compile_seconds: float = 0.0) -> None:
        self.done += n_scen
        self.scenarios += n_scen
        self.agent_steps += agent_steps
        self.run_seconds += seconds
        if not self.enabled:
            return
        rate = self.scenarios / max(self.run_seconds, 1e-9)
        eta = (self.total - self.done) / max(rate, 1e-9)
        width = 24
        filled = int(width * self.done / max(self.total, 1))
        extra = f"  (compiled in {compile_seconds:.1f} s)" if compile_seconds else ""
        self.stream.write(f"sweep [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total}  "
                          f"{rate:.1f} scenarios/s  {self.agent_steps / max(self.run_seconds, 1e-9):.3g} agent-steps/s  "
                          f"ETA {eta:.0f} s{extra}\n")
        self.stream.flush()


def _open_store(spec: SweepSpec, out: pathlib.Path, steps: list[dict], resume: bool) -> dict:
    """Process 0: the manifest of ``out`` (checked against ``spec``, or new),
    written back, with the temporary files of an interrupted run removed."""
    manifest = _store.read_manifest(out)
    if manifest is not None and not resume:
        raise SweepError(f"{out} already holds a sweep ({_store.MANIFEST}); pass --resume to continue it, "
                         "or choose another --out")
    if manifest is not None and manifest["digest"] != spec.digest:
        raise SweepError(f"{out} holds a sweep of a different file (digest {manifest['digest'][:12]}, this file "
                         f"{spec.digest[:12]}); --resume needs the same sweep file, or choose another --out")
    if manifest is None:
        manifest = _store.new_manifest(spec, steps)
    (out / _store.CHUNK_DIR).mkdir(parents=True, exist_ok=True)
    _store.remove_partials(out)
    _store.write_manifest(out, manifest)
    return manifest


def _from_process_0(spec: SweepSpec, done: np.ndarray, error: str | None) -> np.ndarray:
    """Process 0's list of complete chunks, on every process of a multi-process run.

    Every chunk is a collective (the results are gathered to process 0), so
    every process must run the same chunks: the ones process 0 found missing
    in the store (the only process that reads it; the others may not even see
    the same filesystem). Also checks that every process runs the same sweep
    file, and stops them all if process 0 could not open the store."""
    from jax.experimental import multihost_utils

    mine = np.frombuffer(bytes.fromhex(spec.digest), np.uint8).astype(np.int32)
    # Every process's [error flag, digest], on every process: each one stops
    # for the same reason, none is left waiting in a collective.
    rows = multihost_utils.process_allgather(np.concatenate([[int(error is not None)], mine]).astype(np.int32))
    if rows[0, 0]:
        raise SweepError(error if error is not None else "process 0 could not open --out (its error says why)")
    other = [i for i in range(rows.shape[0]) if not np.array_equal(rows[i, 1:], rows[0, 1:])]
    if other:
        raise SweepError(f"processes {other} run a different sweep file than process 0 (digest "
                         f"{bytes(rows[other[0], 1:].astype(np.uint8)).hex()[:12]}, process 0: "
                         f"{bytes(rows[0, 1:].astype(np.uint8)).hex()[:12]}); give every process the same file")
    return multihost_utils.broadcast_one_to_all(done.astype(np.int32)).astype(bool)


def run_sweep(spec: SweepSpec, out: str | pathlib.Path, *, resume: bool = False, devices: tuple | None = None,
              progress: bool = True, on_chunk: Callable[[dict], None] | None = None) -> dict:
    """Run (or continue) a sweep into ``out``; returns the ``summary.json`` body.

    Args:
      spec: a validated :class:`SweepSpec`.
      out: the result directory (created).
      resume: continue from the complete chunks a previous run left; without
        it an existing sweep in ``out`` is an error.
      devices: the devices to shard over (default: all).
      progress: write the progress line to stderr.
      on_chunk: called after each chunk is written with its plan entry.
    """
    out = pathlib.Path(out)
    writer = jax.process_index() == 0
    steps = plan(spec)
    manifest, done, error = None, np.zeros(len(steps), bool), None
    if writer:  # only process 0 reads or writes the store
        try:
            manifest = _open_store(spec, out, steps, resume)
            done = np.array([_store.chunk_complete(out, manifest, s["name"]) for s in steps], bool)
        except SweepError as err:
            error = str(err)
    if jax.process_count() > 1:
        done = _from_process_0(spec, done, error)
    elif error is not None:
        raise SweepError(error)
    todo = [s for s, d in zip(steps, done) if not d]
    bar = Progress(spec.n_scenarios, spec.n_scenarios - sum(s["stop"] - s["start"] for s in todo), enabled=progress)
    n_steps = steps_per_scenario(spec)
    t_start, compile_total, run_total, agent_steps = time.perf_counter(), 0.0, 0.0, 0
    for s in todo:
        n = s["n_agents"]
        prog = program(spec, n, devices)
        idx = np.arange(s["start"], s["stop"])
        keep = idx.size
        # Whole calls of prog.batch scenarios; the last is padded with repeats.
        padded = np.concatenate([idx, np.full(-keep % prog.batch, idx[-1])])
        d = draw_scenarios(spec, n, padded)
        before = prog.compile_seconds
        t0 = time.perf_counter()
        parts = [prog(jax.tree.map(lambda a, lo=lo: a[lo:lo + prog.batch], d)) for lo in range(0, padded.size, prog.batch)]
        res = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        compiled = prog.compile_seconds - before
        seconds = time.perf_counter() - t0 - compiled
        compile_total += compiled
        run_total += seconds
        agent_steps += keep * n * n_steps
        if writer:
            arrays = _columns(d, res, n, padded, keep) | _trajectories(spec, d, n, padded, keep)
            _store.write_chunk(out, manifest, s["name"], arrays, {"n_agents": n, "start": s["start"], "stop": s["stop"]})
        bar.update(keep, keep * n * n_steps, seconds, compiled)
        if on_chunk is not None:
            on_chunk(s)

    timing = {"wall_seconds": time.perf_counter() - t_start, "compile_seconds": compile_total,
              "run_seconds": run_total, "scenarios_run": int(sum(s["stop"] - s["start"] for s in todo)),
              "agent_steps": int(agent_steps), "agent_steps_per_second": agent_steps / max(run_total, 1e-9),
              "rk4_steps_per_scenario": n_steps, "devices": [str(dv) for dv in (devices or jax.devices())]}
    if not writer:  # other processes of a multi-host run: process 0 holds the results
        return {"timing": timing}
    body = summary(_store.load_columns(out), spec.n_scenarios)
    body["timing"] = timing
    _store.atomic_write_bytes(out / "summary.json", json.dumps(body, indent=1).encode())
    return body
