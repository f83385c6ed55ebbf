import mrmjax  # noqa: F401  (first: enables float64)

import copy
import dataclasses
import io
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

import _browser  # tests/_browser.py

from mrmjax import sweep
from mrmjax.sweep import _store
from mrmjax.sweep._config import SweepError, parse_sweep

REPO = pathlib.Path(__file__).resolve().parents[1]

#: A tiny sweep: 12 three-agent teams of every graph family, 0.2 s, 3 chunks.
BASE = {
    "name": "tiny", "seed": 3, "n_scenarios": 12, "n_agents": 3, "chunk_size": 4, "device_batch": 2,
    "controller": "c29",
    "horizon": 0.2, "save_every": 0.05, "settle_threshold": 0.25,
    "integrator": {"dt": 5e-4},
    "graph": {"families": ["random", "geometric", "ring", "path", "star", "complete"], "leader_count": [1, 2]},
    "robot": {"length_spread": 0.1, "mass_spread": 0.2},
    "initial": {"qd_max": 0.5, "vhat_spread": 1.0, "ahat_k_error": 0.2, "ahat_d_error": 0.5},
    "gains": {"alpha": [10.0, 50.0], "k4": 5.0},
    "trajectories": {"indices": [1, 6], "every": 0.05},
}


def _toml(cfg: dict) -> str:
    """A TOML rendering of a two-level dict of numbers, strings and lists."""
    val = lambda v: json.dumps(v) if not isinstance(v, bool) else str(v).lower()
    top = [f"{k} = {val(v)}" for k, v in cfg.items() if not isinstance(v, dict)]
    tables = [f"[{k}]\n" + "\n".join(f"{kk} = {val(vv)}" for kk, vv in v.items()) for k, v in cfg.items()
              if isinstance(v, dict)]
    return "\n".join(top) + "\n\n" + "\n\n".join(tables) + "\n"


def _with(path: str, value) -> dict:
    cfg = copy.deepcopy(BASE)
    *heads, last = path.split(".")
    d = cfg
    for h in heads:
        d = d.setdefault(h, {})
    d[last] = value
    return cfg


class _Compiles:
    """Counts XLA backend compilations while active."""

    def __init__(self):
        self.count = 0

    def _listener(self, event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            self.count += 1

    def __enter__(self):
        jax.monitoring.register_event_duration_secs_listener(self._listener)
        return self

    def __exit__(self, *exc):
        jax.monitoring.unregister_event_duration_listener(self._listener)


def _chunks_equal(a: pathlib.Path, b: pathlib.Path) -> None:
    ca, cb = _store.load_chunks(a), _store.load_chunks(b)
    assert [e["file"] for e, _ in ca] == [e["file"] for e, _ in cb]
    for (_, x), (_, y) in zip(ca, cb):
        assert sorted(x) == sorted(y)
        for k in x:
            assert x[k].dtype == y[k].dtype and x[k].shape == y[k].shape, k
            assert x[k].tobytes() == y[k].tobytes(), f"column {k} differs"


def _summary_without_timing(path: pathlib.Path) -> dict:
    body = json.loads((path / "summary.json").read_text())
    body.pop("timing", None)
    return body


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of BASE, with compilations counted chunk by chunk."""
    root = tmp_path_factory.mktemp("sweep")
    (root / "tiny.toml").write_text(_toml(BASE))
    spec = parse_sweep(root / "tiny.toml")
    counts = []
    with _Compiles() as c:
        body = sweep.run_sweep(spec, root / "ref", progress=False, on_chunk=lambda s: counts.append(c.count))
    return dict(root=root, spec=spec, out=root / "ref", body=body, counts=counts)


# -- validation -----------------------------------------------------------------------
@pytest.mark.parametrize("path, value, names", [
    ("graph.leader_count", 0, "graph.leader_count"),
    ("graph.leader_count", [0, 2], "graph.leader_count"),
    ("gains.k4", -1.0, "gains.k4"),
    ("gains.alpha", [-5.0, 5.0], "gains.alpha"),
    ("graph.edge_prob", 0.5, "graph.edge_prob"),
    ("colour", "red", "colour"),
    ("n_agents", 1, "n_agents"),
    ("n_agents", [1, 4], "n_agents"),
    ("graph.families", ["ring", "hypercube"], "hypercube"),
    ("initial.min_abs_sin_q2", 1.5, "initial.min_abs_sin_q2"),
    ("initial.task_radius", -0.1, "initial.task_radius"),
    ("robot.length_spread", 0.5, "leader"),
    ("horizon", 0.23, "save_every"),
    ("controller", "observer", "controller"),
    ("device_batch", 3, "device_batch"),
    ("integrator.schedule", [[0.1, 1e-4], [0.05, 1e-5]], "strictly increasing t_end"),
    ("integrator.schedule", [[0.1, 1e-4], [0.1, 1e-5]], "strictly increasing t_end"),
    ("trajectories.indices", [3, 12], "trajectories.indices"),
    ("trajectories.every", 0.07, "trajectories.every"),
    ("graph.sequence", {"graphs": 1, "dwell": 0.1}, "graph.sequence.graphs"),
    ("graph.sequence", {"graphs": 3, "dwell": [0.2, 0.1]}, "graph.sequence.dwell"),
    ("graph.sequence", {"graphs": 3}, "graph.sequence"),
])
def test_bad_entry_is_rejected_naming_it_before_compiling(path, value, names):
    with _Compiles() as c:
        with pytest.raises(SweepError, match=names.replace(".", r"\.")):
            parse_sweep(_with(path, value))
    assert c.count == 0


def test_leader_probability_zero_and_both_leader_keys_are_rejected():
    cfg = _with("graph.leader_probability", 0.0)
    del cfg["graph"]["leader_count"]
    with pytest.raises(SweepError, match=r"graph\.leader_probability.*empty"):
        parse_sweep(cfg)
    with pytest.raises(SweepError, match="not both"):
        parse_sweep(_with("graph.leader_probability", 0.5))


def test_sweep_main_reports_bad_file_without_compiling(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text(_toml(_with("gains.k2", -8.0)))
    with _Compiles() as c:
        rc = sweep.sweep_main([str(f), "--out", str(tmp_path / "out")])
    assert rc == 2 and c.count == 0
    assert "gains.k2" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
    assert sweep.sweep_main([str(f), "--out", str(tmp_path / "out"), "--cpu-devices", "0"]) == 2
    assert "--cpu-devices must be >= 1" in capsys.readouterr().err


def test_small_example_file_is_valid():
    spec = parse_sweep(REPO / "experiments" / "sweeps" / "small.toml")
    assert spec.n_scenarios == 512 and spec.sizes == (4,) and spec["controller"] == "c29"
    assert spec["horizon"] == 20.0 and len(sweep.plan(spec)) >= 4


def test_implementation_example_is_valid_and_draws_small_toml_teams():
    spec = parse_sweep(REPO / "experiments" / "sweeps" / "implementation.toml")
    small = parse_sweep(REPO / "experiments" / "sweeps" / "small.toml")
    assert spec.sampled and spec.n_scenarios == 512 and set(spec.implementation["dists"]) == {"control_period", "delay", "loss"}
    differ = {k for k in spec.config if spec.config[k] != small.config.get(k)}
    assert differ == {"name", "description", "horizon", "integrator", "implementation"}


def test_large_example_and_its_pilot_are_valid():
    spec = parse_sweep(REPO / "experiments" / "sweeps" / "large.toml")
    assert spec.n_scenarios >= 10_000 and spec.sizes == (4, 5, 6, 7, 8) and spec["controller"] == "c29"
    pilot = parse_sweep(REPO / "experiments" / "sweeps" / "pilot.toml")
    differ = {k for k in spec.config if spec.config[k] != pilot.config[k]}
    assert differ == {"name", "description", "n_scenarios", "chunk_size", "device_batch"}


# -- scenario distributions ----------------------------------------------------------------
def test_draws_respect_the_distribution_and_depend_only_on_seed_and_index():
    cfg = _with("n_agents", 5)
    cfg["initial"]["min_abs_sin_q2"] = 0.4
    spec = parse_sweep(cfg)
    d = sweep.draw_scenarios(spec, 5, np.arange(64))
    a, b = d.adjacency, d.leader_access
    assert np.all(a == np.swapaxes(a, 1, 2)) and np.all(np.diagonal(a, axis1=1, axis2=2) == 0)
    for ai, bi in zip(a, b):
        mrmjax.validate(ai, bi)  # connected, leader set non-empty
    assert set(np.unique((b > 0).sum(-1))) == {1, 2}
    assert set(np.unique(d.family)) == set(range(6))
    fams = BASE["graph"]["families"]
    degrees = {f: a[d.family == i].sum(-1) for i, f in enumerate(fams)}
    assert np.all(degrees["ring"] == 2) and np.all(degrees["complete"] == 4)
    assert np.all(np.sort(degrees["star"], -1) == [1, 1, 1, 1, 4]) and np.all(np.sort(degrees["path"], -1) == [1, 1, 2, 2, 2])
    assert np.all(np.abs(np.sin(d.q[..., 1])) >= 0.4)
    x = np.stack([d.l1 * np.cos(d.q[..., 0]) + d.l2 * np.cos(d.q.sum(-1)),
                  d.l1 * np.sin(d.q[..., 0]) + d.l2 * np.sin(d.q.sum(-1))], -1)
    assert np.all(np.linalg.norm(x - np.array([1.5, 1.0]), axis=-1) <= 0.3 + 1e-12)  # within task_radius of X0(0)
    assert np.all(np.abs(d.l1 / 1.0 - 1) <= 0.1) and np.all(np.abs(d.m2 - 1) <= 0.2)
    assert np.all(np.abs(d.ahat_k / d.a_k - 1) <= 0.2) and np.all(np.abs(d.ahat_d / d.a_d - 1) <= 0.5)
    assert np.all(np.abs(d.qd) <= 0.5) and np.all(np.abs(d.vhat - [0.0, 0.5]) <= 1.0)
    assert np.all((d.gains["alpha"] >= 10) & (d.gains["alpha"] <= 50)) and np.all(d.gains["k4"] == 5.0)
    # Same seed and index, same scenario, whatever else is drawn with it.
    again = sweep.draw_scenarios(spec, 5, np.arange(40, 48))
    for f in ("adjacency", "leader_access", "q", "ahat_d"):
        assert np.array_equal(getattr(again, f), getattr(d, f)[40:48])
    other = sweep.draw_scenarios(parse_sweep(dict(cfg, seed=4)), 5, np.arange(40, 48))
    assert not np.array_equal(other.q, again.q)


def test_leader_probability_sets_are_never_empty():
    cfg = _with("graph.leader_probability", 0.05)
    del cfg["graph"]["leader_count"]
    d = sweep.draw_scenarios(parse_sweep(cfg), 3, np.arange(64))
    assert np.all((d.leader_access > 0).sum(-1) >= 1)


def test_impossible_rejection_sampling_names_the_entry():
    cfg = _with("graph.edge_probability", 0.01)
    cfg["graph"].update(families=["random"], max_tries=2)
    with pytest.raises(SweepError, match=r"graph\.edge_probability"):
        sweep.draw_scenarios(parse_sweep(cfg), 6, np.arange(8))
    cfg = _with("graph.geometric_radius", 0.01)
    cfg["graph"].update(families=["geometric"], max_tries=2)
    with pytest.raises(SweepError, match=r"graph\.geometric_radius"):
        sweep.draw_scenarios(parse_sweep(cfg), 6, np.arange(8))
    cfg = _with("initial.min_abs_sin_q2", 0.99)
    cfg["initial"].update(task_radius=0.01, max_tries=2)
    cfg["robot"]["length_spread"] = 0.0  # then |sin q2| ≈ 0.94 near X0(0): never 0.99
    with pytest.raises(SweepError, match=r"initial\.min_abs_sin_q2"):
        sweep.draw_scenarios(parse_sweep(cfg), 3, np.arange(8))


# -- one compile, results on disk, resume ------------------------------------------------------
def test_one_compilation_serves_every_chunk_and_topology(reference):
    counts, out = reference["counts"], reference["out"]
    assert len(counts) == 3
    assert counts[1] == counts[0] and counts[2] == counts[0], f"compilations after the first chunk: {counts}"
    assert sweep.program(reference["spec"], 3).n_compiles == 1
    cols = sweep.load_columns(out)
    assert len(np.unique(cols["family"])) >= 3 and len(np.unique(cols["n_edges"])) >= 2


def test_summaries_and_store(reference):
    out, body = reference["out"], reference["body"]
    m = _store.read_manifest(out)
    assert sorted(m["chunks"]) == ["n03_00000", "n03_00001", "n03_00002"]
    cols = sweep.load_columns(out)
    assert np.array_equal(cols["index"], np.arange(12))
    for k in sweep.SUMMARY_FIELDS:
        assert cols[k].shape == (12,), k
    assert not cols["nonfinite"].any()
    assert np.all(cols["peak_error"] >= cols["final_error"]) and np.all(cols["final_error"] > 0)
    assert np.all(cols["lambda_min_h"] > 0) and np.all(cols["min_w"] > 0)
    lam = [np.linalg.eigvalsh(np.diag(a.sum(-1)) - a + np.diag(b))[0]
           for _, c in _store.load_chunks(out) for a, b in zip(c["adjacency"], c["leader_access"])]
    assert np.allclose(lam, cols["lambda_min_h"], rtol=1e-12)
    st = cols["settling_time"]
    settled = np.isfinite(st)
    assert settled.any() and np.all(cols["final_error"][settled] <= 0.25) and np.all(cols["final_error"][~settled] > 0.25)
    saved = json.loads((out / "summary.json").read_text())
    for key in ("n_scenarios", "n_complete", "n_nonfinite"):
        assert saved[key] == body[key]
    assert saved["n_scenarios"] == 12 and saved["n_complete"] == 12
    for key in ("final_error", "settling_time"):
        assert set(saved[key]) >= {"mean", "median", "p95"}
    assert saved["final_error"]["median"] == pytest.approx(np.median(cols["final_error"]))
    assert saved["timing"]["agent_steps"] == 12 * 3 * 400


def test_summaries_match_the_recorded_trajectories(reference):
    """The trajectories recorded for scenarios 1 and 6 (mrmjax.rollout with
    mrmjax.default_save, a separate program) reproduce their summaries."""
    cols = sweep.load_columns(reference["out"])
    trajs = sweep.load_trajectories(reference["out"])
    assert sorted(trajs) == [1, 6]
    for i, tr in trajs.items():
        assert np.allclose(tr["t"], np.arange(5) * 0.05) and tr["X"].shape == (5, 3, 2) and tr["tau"].shape == (5, 3, 2)
        worst = np.linalg.norm(tr["X"] - tr["X0"][:, None], axis=-1).max(-1)
        assert cols["final_error"][i] == pytest.approx(worst[-1], rel=1e-10)
        assert cols["peak_error"][i] == pytest.approx(worst.max(), rel=1e-10)
        above = np.nonzero(worst > 0.25)[0]
        want = np.inf if worst[-1] > 0.25 else (0.0 if above.size == 0 else 0.05 * (above[-1] + 1))
        assert cols["settling_time"][i] == pytest.approx(want)
        assert cols["peak_torque"][i] >= np.abs(tr["tau"]).max() * (1 - 1e-12)
        tau2 = np.sum(tr["tau"] ** 2, axis=(1, 2))
        assert cols["effort"][i] == pytest.approx(np.sum(0.5 * (tau2[1:] + tau2[:-1]) * 0.05), rel=1e-10)
        ahat_k = tr["ahat_k"][-1]
        _, c = _store.load_chunks(reference["out"])[i // 4]
        a_k = c["a_k"][i % 4]
        rel = np.max(np.linalg.norm(ahat_k - a_k, axis=-1) / np.linalg.norm(a_k, axis=-1))
        assert cols["ahat_k_error"][i] == pytest.approx(rel, rel=1e-10)


def test_controller_43_over_two_team_sizes(tmp_path):
    """A c43 sweep over teams of 3 and 4 (``large.toml``'s shape, tiny): one
    group of chunks per size, every scenario complete and finite, and the
    summaries of the recorded trajectories (``mrmjax.rollout``, a separate
    program; the two scenarios of the 4-agent chunk, so one program) match."""
    cfg = copy.deepcopy(BASE)
    # Both recorded scenarios of one size: one trajectory program (mrmjax.rollout) for them.
    cfg.update(name="c43_sizes", controller="c43", n_agents=[3, 4], n_scenarios=4, chunk_size=2,
               trajectories={"indices": [2, 3], "every": 0.05})
    cfg["gains"] = {"alpha": 20.0, "k5": [8.0, 12.0], "lambda1": 10.0}
    cfg["integrator"] = {"dt": 1e-4}  # (43)'s start: scenario 2 peaks at 4.7e4 N·m and diverges at 2.5e-4
    spec = parse_sweep(cfg)
    assert spec.sizes == (3, 4)
    body = sweep.run_sweep(spec, tmp_path / "run", progress=False)
    assert sorted(_store.read_manifest(tmp_path / "run")["chunks"]) == ["n03_00000", "n04_00000"]
    cols = sweep.load_columns(tmp_path / "run")
    assert cols["n_agents"].tolist() == [3, 3, 4, 4] and not cols["nonfinite"].any()
    assert body["n_complete"] == 4 and set(body["by_n_agents"]) == {"3", "4"}
    for i, tr in sweep.load_trajectories(tmp_path / "run").items():
        assert tr["X"].shape == (5, cols["n_agents"][i], 2)
        worst = np.linalg.norm(tr["X"] - tr["X0"][:, None], axis=-1).max(-1)
        assert cols["final_error"][i] == pytest.approx(worst[-1], rel=1e-10)
        assert cols["peak_error"][i] == pytest.approx(worst.max(), rel=1e-10)


def test_existing_results_need_resume_and_the_same_file(reference, tmp_path):
    with pytest.raises(SweepError, match="--resume"):
        sweep.run_sweep(reference["spec"], reference["out"], progress=False)
    with pytest.raises(SweepError, match="different file"):
        sweep.run_sweep(parse_sweep(_with("seed", 99)), reference["out"], resume=True, progress=False)


class _Killed(Exception):
    pass


def test_interrupted_then_resumed_is_bit_identical(reference, tmp_path):
    spec, out = reference["spec"], tmp_path / "run"

    def die_after_first(step):
        raise _Killed

    with pytest.raises(_Killed):
        sweep.run_sweep(spec, out, progress=False, on_chunk=die_after_first)
    m = _store.read_manifest(out)
    assert sorted(m["chunks"]) == ["n03_00000"]
    # What a kill in the middle of the second chunk leaves: the chunk renamed into
    # place but not yet in the manifest (here with wrong bytes), and a temporary file.
    (out / "chunks" / "n03_00001.npz").write_bytes(b"half a chunk")
    (out / "chunks" / ".tmp-n03_00002.npz.123").write_bytes(b"partial")
    assert len(_store.load_chunks(out)) == 1  # neither is read as complete
    sweep.run_sweep(spec, out, resume=True, progress=False)
    assert not list((out / "chunks").glob(".tmp-*"))
    _chunks_equal(reference["out"], out)
    assert _summary_without_timing(out) == _summary_without_timing(reference["out"])


def test_a_corrupted_listed_chunk_is_recomputed(reference, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(reference["out"], out)
    (out / "chunks" / "n03_00002.npz").write_bytes(b"bit rot")
    body = sweep.run_sweep(reference["spec"], out, resume=True, progress=False)
    assert body["timing"]["scenarios_run"] == 4
    _chunks_equal(reference["out"], out)


@pytest.mark.slow
def test_sigkill_then_resume_is_bit_identical(reference, tmp_path):
    """A real ``kill -9`` of ``mrmjax sweep`` after its first chunk, then ``--resume``."""
    toml, out = reference["root"] / "tiny.toml", tmp_path / "run"
    code = "import sys, mrmjax.sweep as s; sys.exit(s.sweep_main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, str(toml), "--out", str(out), "--quiet"], cwd=REPO,
                            env=dict(os.environ, PYTHONPATH=str(REPO)))
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        m = _store.read_manifest(out) if (out / "manifest.json").exists() else None
        if m and m["chunks"]:
            break
        time.sleep(0.01)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    m = _store.read_manifest(out)
    assert 1 <= len(m["chunks"]) < 3, "the run finished before it could be killed"
    assert sweep.sweep_main([str(toml), "--out", str(out), "--resume", "--quiet"]) == 0
    _chunks_equal(reference["out"], out)
    assert _summary_without_timing(out) == _summary_without_timing(reference["out"])


# -- health in statistics -------------------------------------------------------------------------
def test_nonfinite_trajectory_is_flagged_and_excluded(reference):
    spec = reference["spec"]
    prog = sweep.program(spec, 3)
    assert prog.batch == 2
    d = sweep.draw_scenarios(spec, 3, np.arange(4))
    q = d.q.copy()
    q[2, 0, 0] = np.nan
    bad = dataclasses.replace(d, q=q)
    parts = [prog(jax.tree.map(lambda a, lo=lo: a[lo:lo + 2], bad)) for lo in (0, 2)]
    assert prog.n_compiles == 1
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    assert cols["nonfinite"].tolist() == [False, False, True, False]
    assert np.isnan(cols["settling_time"][2]) and np.all(np.isfinite(cols["settling_time"][[0, 1, 3]]) | np.isinf(cols["settling_time"][[0, 1, 3]]))
    cols.update(index=np.arange(4), n_agents=np.full(4, 3))
    body = sweep.summary(cols, 4)
    assert body["n_nonfinite"] == 1 and body["final_error"]["n"] == 3
    assert body["final_error"]["mean"] == pytest.approx(np.mean(cols["final_error"][[0, 1, 3]]))
    assert np.isfinite(body["final_error"]["p95"]) and np.isfinite(body["peak_torque"]["mean"])


def test_statistics_count_and_exclude_unhealthy_scenarios():
    cols = dict(index=np.arange(6), n_agents=np.array([4, 4, 4, 5, 5, 5]),
                nonfinite=np.array([0, 1, 0, 0, 0, 0], bool), diverged=np.array([0, 0, 0, 0, 1, 0], bool),
                final_error=np.array([0.1, np.nan, 0.3, 0.2, 3.0, 0.4]),
                settling_time=np.array([1.0, np.nan, np.inf, 2.0, np.inf, 4.0]),
                peak_torque=np.ones(6), min_w=np.ones(6))
    body = sweep.summary(cols, 8)
    assert (body["n_scenarios"], body["n_complete"], body["n_nonfinite"], body["n_diverged"], body["n_settled"]) == (8, 6, 1, 1, 3)
    assert body["final_error"]["mean"] == pytest.approx(0.25) and body["final_error"]["n"] == 4
    assert body["settling_time"]["median"] == pytest.approx(2.0)
    assert body["by_n_agents"]["5"]["final_error"]["n"] == 2 and body["by_n_agents"]["4"]["n_nonfinite"] == 1


# -- sharding ----------------------------------------------------------------------------------
def test_four_devices_give_the_one_device_results(reference, tmp_path):
    """The batch sharded over 4 host devices (``--cpu-devices 4``) gives chunks
    bit-identical to the one-device run: every device runs the same one-device
    executable."""
    toml = reference["root"] / "tiny.toml"
    code = ("import sys, jax, mrmjax.sweep as s\n"
            "assert s.sweep_main([sys.argv[1], '--out', sys.argv[2], '--quiet', '--cpu-devices', '4']) == 0\n"
            "assert jax.device_count() == 4, jax.devices()\n"
            "p = s.program(s.parse_sweep(sys.argv[1]), 3)\n"
            "assert p.mesh.devices.size == 4 and p.batch == 4 * p.spec.device_batch\n"
            "assert p.n_compiles == 1 and len(p.compiled) == 4\n")
    env = dict(os.environ, PYTHONPATH=str(REPO))  # the suite's XLA flags and compilation cache too
    r = subprocess.run([sys.executable, "-c", code, str(toml), str(tmp_path / "a")], cwd=REPO,
                       env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert len(json.loads((tmp_path / "a" / "summary.json").read_text())["timing"]["devices"]) == 4
    _chunks_equal(reference["out"], tmp_path / "a")
    assert _summary_without_timing(reference["out"]) == _summary_without_timing(tmp_path / "a")


# -- progress and report -------------------------------------------------------------------------
def test_progress_line_has_rates_and_eta():
    buf = io.StringIO()
    p = sweep.Progress(total=100, done=20, stream=buf)
    p.update(30, 30 * 4 * 1000, seconds=2.0, compile_seconds=5.0)
    line = buf.getvalue()
    assert "50/100" in line and "15.0 scenarios/s" in line and "6e+04 agent-steps/s" in line
    assert "ETA 3 s" in line and "compiled in 5.0 s" in line


def test_sweep_main_resume_of_a_finished_run_and_report(reference, tmp_path, capsys):
    out = tmp_path / "done"
    shutil.copytree(reference["out"], out)
    assert sweep.sweep_main([str(reference["root"] / "tiny.toml"), "--out", str(out), "--resume", "--quiet"]) == 0
    assert "12/12 scenarios" in capsys.readouterr().out
    assert sweep.report_main([str(out)]) == 0
    text = capsys.readouterr().out
    assert "| all | 12 |" in text
    for name in ("distributions.png", "against_graph.png", "by_family.png"):
        assert (out / "plots" / name).stat().st_size > 1000
    assert json.loads((out / "summary.json").read_text())["n_complete"] == 12
    assert sweep.report_main([str(tmp_path / "nothing")]) == 2
    page = (out / "index.html").read_text()  # the folder's page: health, the table, plots, configuration
    assert "12/12 scenarios complete" in page and "<td>all</td><td class=\"num\">12</td>" in page
    assert page.count("data:image/png;base64,") == 3 and "<script" not in page and 'name = "tiny"' in page
    _browser.check_page(out / "index.html", 3)  # last: skips without a browser


def test_importing_sweep_does_not_import_matplotlib():
    code = "import sys, mrmjax.sweep; assert 'matplotlib' not in sys.modules"
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=dict(os.environ, PYTHONPATH=str(REPO)),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


# -- any robot ------------------------------------------------------------------------------
def test_sweep_around_a_serial_arm_scenario():
    """``robot.scenario = "spatial3"``: the PUMA team's robot, leader, damping
    and gains; each link's inertial parameters scaled by its drawn factor (a_d
    against K π of the links rebuilt with scaled mass and inertia by
    ``inertial_params``), postures within ``q_spread`` of ``initial.q`` with
    ``|det J| ≥ min_abs_det_j``, ``v̂`` around the tilted circle's ``Ẋ0(0)``,
    the estimates within their relative errors; the planar arm's keys rejected."""
    from mrmjax.robots.serial import inertial_params
    from mrmjax.sweep._program import params_of

    cfg = {"name": "puma", "seed": 1, "n_scenarios": 3, "n_agents": 4, "horizon": 1.0, "save_every": 0.1,
           "graph": {"families": ["ring"], "leader_count": 2},
           "robot": {"scenario": "spatial3", "mass_spread": 0.3},
           "initial": {"q_spread": 0.2, "min_abs_det_j": 0.07, "vhat_spread": 0.05, "ahat_k_error": 0.1,
                       "ahat_d_error": 0.4}}
    spec = parse_sweep(cfg)
    robot = spec.robot
    assert spec.serial and robot.n_x == 3 and float(spec["singularity"]["w0"]) == 0.02
    d = sweep.draw_scenarios(spec, 4, np.arange(3))
    scale = d.body["mass_scale"]
    assert scale.shape == (3, 4, 3) and np.all(np.abs(scale - 1) <= 0.3) and np.std(scale) > 0.05
    table = mrmjax.read_config("spatial3")["robot"]["table"]
    for s_team, ad_team in zip(scale, d.a_d):
        for s, ad in zip(s_team, ad_team):
            pi = np.concatenate([inertial_params(r["mass"] * f, r["com"], f * np.diag(np.array(r["inertia"])[[0, 3, 5]]))
                                 for r, f in zip(table, s)])
            np.testing.assert_allclose(ad, np.asarray(robot.base_map) @ pi, rtol=1e-12, atol=1e-14)
    q_c = np.mean(mrmjax.read_config("spatial3")["initial"]["q"], axis=0)
    assert np.all(np.abs(d.q - q_c) <= 0.2)

    def wrist(q):  # the PUMA's standard DH matrices, multiplied here
        dh = lambda th, dd, a, al: np.array([[np.cos(th), -np.sin(th) * np.cos(al), np.sin(th) * np.sin(al), a * np.cos(th)],
                                             [np.sin(th), np.cos(th) * np.cos(al), -np.cos(th) * np.sin(al), a * np.sin(th)],
                                             [0, np.sin(al), np.cos(al), dd], [0, 0, 0, 1]])
        t = dh(q[0], 0, 0, np.pi / 2) @ dh(q[1], 0, 0.4318, 0) @ dh(q[2], 0.15005, 0.0203, -np.pi / 2)
        return (t @ [0, 0, 0.4318, 1])[:3]

    for q in d.q.reshape(-1, 3):  # |det J| by central differences
        jac = np.stack([(wrist(q + 1e-6 * e) - wrist(q - 1e-6 * e)) / 2e-6 for e in np.eye(3)], 1)
        assert abs(np.linalg.det(jac)) >= 0.07 * (1 - 1e-6)
    n = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)  # the circle's normal; phase 0, so Ẋ0(0) = r ω v, v = n × u
    xd0 = 0.1 * np.cross(n, [n[2], 0.0, -n[0]])
    assert np.all(np.abs(d.vhat - xd0) <= 0.05)
    assert np.all(np.abs(d.ahat_k / d.a_k - 1) <= 0.1)
    nz = np.abs(d.a_d) > 1e-12
    assert np.all(np.abs(d.ahat_d[nz] / d.a_d[nz] - 1) <= 0.4)
    params = params_of(spec, jax.tree.map(lambda a: a[0], d))
    assert params.robot is robot and params.base.shape == (4, 3)
    for bad, match in (({"robot": {"scenario": "spatial3", "l1": 1.0}}, r"robot.l1 applies to the planar arm"),
                       ({"robot": {"model": "dh", "table": table}}, r"initial.q is missing"),
                       ({"robot": {"scenario": "sim2"}}, r"robot.scenario = 'sim2' has the planar arm")):
        with pytest.raises(SweepError, match=match):
            parse_sweep({**cfg, **bad, "initial": {}, "leader": {"kind": "circle", "center": [0.45, -0.05, 0.3],
                                                                 "radius": 0.1, "omega": 1.0, "normal": [0, 0, 1]}})


# -- implementation effects drawn (issue 12 item 6) ------------------------------------------------
#: BASE as digital controllers on a switching sequence of three graphs: distinct
#: distributions for each drawn key, so a swap shows.
SAMPLED = dict(
    {k: v for k, v in BASE.items() if k not in ("integrator", "trajectories")},
    name="tiny_sampled", n_scenarios=2, chunk_size=2, seed=8,
    graph=dict(BASE["graph"], sequence={"graphs": 3, "dwell": [0.02, 0.12]}),
    initial={"qd_max": 0.1, "vhat_spread": 0.1, "ahat_k_error": 0.05, "ahat_d_error": 0.1},
    implementation={"plant_step": 2.5e-4, "control_period": {"choice": [5e-4, 1e-3]}, "delay": [1, 3],
                    "loss": [0.05, 0.3], "noise_q": {"log_uniform": [1e-5, 1e-3]}, "noise_dX": 2e-3,
                    "quantization_q": {"choice": [1e-4, 2e-4]}})


def _sampled_with(**impl) -> dict:
    cfg = copy.deepcopy(SAMPLED)
    cfg["implementation"].update(impl)
    return cfg


@pytest.mark.parametrize("impl, names", [
    ({"plant_step": None}, r"implementation\.plant_step is missing"),
    ({"control_period": None}, r"implementation\.control_period is missing"),
    ({"plant_step": 3e-4}, r"whole multiple of implementation\.plant_step"),
    ({"control_period": [5e-4, 1.1e-3]}, r"whole multiple of implementation\.plant_step"),
    ({"control_period": 1e-4}, r"implementation\.control_period.*outside"),
    ({"delay": [0, 1.5]}, r"implementation\.delay.*whole numbers"),
    ({"delay": {"choice": [-1, 2]}}, r"implementation\.delay.*outside"),
    ({"loss": [0.1, 1.5]}, r"implementation\.loss.*outside"),
    ({"loss": [0.3, 0.1]}, r"implementation\.loss.*low must be ≤ high"),
    ({"noise_q": {"log_uniform": [0.0, 1e-3]}}, r"implementation\.noise_q.*low > 0"),
    ({"noise_q": {"choice": []}}, r"implementation\.noise_q.*choice takes"),
    ({"noise_X": {"normal": [0, 1]}}, r"implementation\.noise_X.*must be a number"),
    ({"noise_X": [1e-3]}, r"implementation\.noise_X.*\[low, high\]"),
    ({"seed": 3}, r"'implementation\.seed'.*impl_seed"),
    ({"filter_update": "exact"}, r"implementation\.filter_update"),
])
def test_bad_implementation_entry_is_rejected_before_compiling(impl, names):
    cfg = _sampled_with(**{k: v for k, v in impl.items() if v is not None})
    for k in [k for k, v in impl.items() if v is None]:
        del cfg["implementation"][k]
    with _Compiles() as c:
        with pytest.raises(SweepError, match=names):
            parse_sweep(cfg)
    assert c.count == 0


def test_implementation_excludes_the_integrator_and_needs_the_save_grid_on_plant_steps():
    with pytest.raises(SweepError, match=r"\[integrator\] does not apply"):
        parse_sweep(dict(SAMPLED, integrator={"dt": 5e-4}))
    with pytest.raises(SweepError, match=r"save_every = 0\.050125 must be a whole multiple of implementation\.plant_step"):
        parse_sweep(dict(SAMPLED, horizon=0.10025, save_every=0.050125, trajectories={"every": 0.050125}))


def test_implementation_draws_follow_their_distributions_and_keep_the_teams():
    spec = parse_sweep(SAMPLED)  # the next test's spec: one draw program for both
    d = sweep.draw_scenarios(spec, 3, np.arange(40))
    v = d.implementation
    assert set(v) == {"impl_control_period", "impl_ticks", "impl_delay", "impl_loss", "impl_noise_q",
                      "impl_noise_dX", "impl_quantization_q", "impl_seed"}
    assert set(np.unique(v["impl_control_period"])) == {5e-4, 1e-3}
    assert np.array_equal(v["impl_ticks"] * 2.5e-4, v["impl_control_period"])
    assert v["impl_delay"].dtype == np.int32 and set(np.unique(v["impl_delay"])) == {1, 2, 3}
    assert np.all((v["impl_loss"] >= 0.05) & (v["impl_loss"] <= 0.3)) and np.ptp(v["impl_loss"]) > 0.15
    log_q = np.log10(v["impl_noise_q"])
    assert np.all((log_q >= -5) & (log_q <= -3)) and np.sum(log_q < -4) >= 12 and np.sum(log_q > -4) >= 12
    assert np.all(v["impl_noise_dX"] == 2e-3) and set(np.unique(v["impl_quantization_q"])) == {1e-4, 2e-4}
    assert np.unique(v["impl_seed"]).size == 40
    # The graph sequence: each graph connected with a leader, switch times on the save grid, dwells of 1-3 intervals.
    seq = d.sequence
    assert seq["adjacency"].shape == (40, 2, 3, 3) and seq["switch_times"].shape == (40, 2)
    for a_s, b_s in zip(seq["adjacency"], seq["leader_access"]):
        for a, b in zip(a_s, b_s):
            mrmjax.validate(a, b)
    dwell = np.diff(seq["switch_times"], axis=-1, prepend=0.0) / 0.05
    assert np.allclose(dwell, np.round(dwell)) and set(np.round(dwell).astype(int).ravel()) == {1, 2, 3}
    assert np.mean(np.any(seq["adjacency"] != d.adjacency[:, None], axis=(-1, -2))) > 0.5
    # The teams (the first graph too) are those of the same file without [implementation] and graph.sequence.
    plain = sweep.draw_scenarios(parse_sweep(dict(BASE, seed=SAMPLED["seed"], initial=SAMPLED["initial"])), 3, np.arange(8))
    for f in ("adjacency", "leader_access", "family"):
        assert np.array_equal(getattr(plain, f), getattr(d, f)[:8]), f
    for f in ("q", "ahat_d", "vhat"):  # to round-off: the draw program holds the extra draws too
        np.testing.assert_allclose(getattr(d, f)[:8], getattr(plain, f), rtol=1e-13, atol=1e-15, err_msg=f)


def test_a_sampled_sweep_scenario_equals_it_run_alone(tmp_path):
    """Two scenarios of different drawn control periods, delays, losses and
    graph sequences in one compiled program; each, run alone through
    ``mrmjax.simulate`` with ``mrmjax.sampling`` of its stored values (the
    period's own sample loop, ``substeps`` plant steps per sample) and the
    ``SwitchingGraph`` of its stored graphs, gives the same summaries."""
    from mrmjax.sweep._implementation import alone
    from mrmjax.sweep._program import params_of

    spec = parse_sweep(SAMPLED)
    body = sweep.run_sweep(spec, tmp_path / "run", progress=False)
    assert sweep.program(spec, 3).n_compiles == 1 and body["timing"]["rk4_steps_per_scenario"] == 800
    cols = sweep.load_columns(tmp_path / "run")
    d = sweep.draw_scenarios(spec, 3, np.arange(2))
    for k, v in d.implementation.items():
        assert np.array_equal(cols[k], v), k
    assert cols["impl_control_period"].tolist() == [5e-4, 1e-3] and cols["impl_delay"].tolist() == [3, 2]
    assert set(body["by_control_period"]) == {"0.0005", "0.001"} and body["implementation"]["delay"]["max"] == 3
    (_, chunk), = _store.load_chunks(tmp_path / "run")
    assert np.all(chunk["sequence_switch_times"][:, 0] < 0.2)  # each scenario switches within the horizon
    for i in range(2):
        di = jax.tree.map(lambda a: a[i], d)
        period, kw = alone(spec.implementation, di.implementation, 3, "c29")
        graph = mrmjax.SwitchingGraph(np.concatenate([chunk["adjacency"][i][None], chunk["sequence_adjacency"][i]]),
                                      np.concatenate([chunk["leader_access"][i][None], chunk["sequence_leader_access"][i]]),
                                      chunk["sequence_switch_times"][i])
        p = params_of(spec, di)
        p = p.replace(sampling=mrmjax.sampling(3, "c29", period, **kw), graph=graph)
        sol = mrmjax.simulate(p, mrmjax.initial_state(p, di.q, di.qd, di.vhat, di.ahat_k, di.ahat_d), 0.2,
                              save_every=0.05)
        worst = np.linalg.norm(np.asarray(sol.ys["X"]) - np.asarray(sol.ys["X0"])[:, None], axis=-1).max(-1)
        tau2 = np.sum(np.asarray(sol.ys["tau"]) ** 2, axis=(1, 2))
        assert cols["final_error"][i] == pytest.approx(worst[-1], rel=1e-10)
        assert cols["peak_error"][i] == pytest.approx(worst.max(), rel=1e-10)
        assert cols["effort"][i] == pytest.approx(np.sum(0.5 * (tau2[1:] + tau2[:-1]) * 0.05), rel=1e-10)
        assert cols["peak_torque"][i] == pytest.approx(float(np.max(sol.health.peak_torque)), rel=1e-10)
        assert cols["min_w"][i] == pytest.approx(float(np.min(sol.health.min_w)), rel=1e-10)
