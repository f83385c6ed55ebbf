"""Sweeps over several processes (``jax.distributed``), run for real: two local
processes with one CPU device each and the coordinator on 127.0.0.1, launched
as a user launches them (``mrmjax sweep FILE --out DIR --coordinator HOST:PORT
--num-processes 2 --process-id I``), against a one-process run of the same file
(``mrmjax sweep``'s entry point, in the test's process).

Every launch goes through the command line in a subprocess with a timeout, and
every process is killed in a ``finally``. The launches share the suite's persistent
compilation cache (``JAX_COMPILATION_CACHE_DIR``, tests/conftest.py), so the
program that the one-process run compiled is loaded by every launch's
process 0 (JAX writes the cache from process 0 only; process 1 compiles its
device's program in every launch, 5 to 6 s of CPU).

Two launches of two processes run a sweep (the first killed mid-sweep, the
second resuming it), two more fail at their start; hence ``slow``
(deselected by ``make test-fast``, run by ``make test``). An uninterrupted
two-process launch is not run on its own: the killed launch is one until
the kill, and its chunks are compared with the one-process run's.
"""

import mrmjax  # noqa: F401  (first: enables float64)

import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from mrmjax import sweep
from mrmjax.sweep import _store
from mrmjax.sweep._config import parse_sweep

REPO = pathlib.Path(__file__).resolve().parents[1]

#: 16 three-agent teams, 0.1 s at 1 ms: 8 chunks of 2, so each of the two
#: processes runs one scenario per chunk (``device_batch = 1``). The recorded
#: trajectory is in the last chunk: process 0 traces its program just before
#: that chunk, which keeps the sweep from finishing in the instant between the
#: first chunk and the kill.
TOML = """\
name = "tiny-multiprocess"
seed = 3
n_scenarios = 16
n_agents = 3
chunk_size = 2
device_batch = 1
controller = "c29"
horizon = 0.1
save_every = 0.05
settle_threshold = 0.25

[integrator]
dt = 1e-3

[graph]
families = ["random", "ring", "star", "complete"]
leader_count = [1, 2]

[robot]
length_spread = 0.1
mass_spread = 0.2

[initial]
qd_max = 0.5
vhat_spread = 1.0
ahat_k_error = 0.2

[gains]
alpha = [10.0, 50.0]

[trajectories]
indices = [15]
every = 0.05
"""
N_CHUNKS = 8
TIMEOUT = 240  # seconds, for one launch (all its processes)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


#: The suite's compilation cache (conftest.py sets it before this module is imported).
CACHE = pathlib.Path(os.environ.get("JAX_COMPILATION_CACHE_DIR", REPO / ".jax_cache"))


def _env(cache: pathlib.Path) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO), JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(cache),
               JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0", JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES="0")
    for key in ("MRMJAX_COORDINATOR", "MRMJAX_NUM_PROCESSES", "MRMJAX_PROCESS_ID",
                "MRMJAX_DISTRIBUTED", "JAX_COORDINATOR_ADDRESS"):
        env.pop(key, None)
    # This process's XLA flags (conftest.py's, so the launches compile what the
    # in-process reference compiled), without a device-count flag.
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if "force_host_platform_device_count" not in f]
    env["XLA_FLAGS"] = " ".join(flags)
    return env


class _Launch:
    """``mrmjax sweep`` as ``n`` processes (``n = 1``: no distributed flags),
    each one's stdout and stderr in ``log/p<i>.out``, ``.err``."""

    def __init__(self, toml: pathlib.Path | list, out: pathlib.Path, n: int, log: pathlib.Path, *extra: str):
        tomls = toml if isinstance(toml, list) else [toml] * n  # a list: one file per process
        log.mkdir(parents=True)
        self.log, self.procs, self.files = log, [], []
        port = _free_port()
        try:
            for i in range(n):
                argv = [sys.executable, "-m", "mrmjax.cli", "sweep", str(tomls[i]), "--out", str(out), "--quiet", *extra]
                if n > 1:
                    argv += ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n), "--process-id", str(i)]
                self.files += [open(log / f"p{i}.out", "w"), open(log / f"p{i}.err", "w")]
                self.procs.append(subprocess.Popen(argv, cwd=REPO, env=_env(CACHE),
                                                   stdout=self.files[-2], stderr=self.files[-1]))
        except BaseException:
            self.kill()
            raise

    def text(self, i: int, stream: str = "err") -> str:
        return (self.log / f"p{i}.{stream}").read_text(errors="replace")

    def tails(self) -> str:
        return "\n".join(f"--- process {i} stderr:\n{self.text(i)[-3000:]}" for i in range(len(self.procs)))

    def wait(self, timeout: float = TIMEOUT) -> list[int]:
        deadline = time.monotonic() + timeout
        try:
            return [p.wait(timeout=max(deadline - time.monotonic(), 0.1)) for p in self.procs]
        except subprocess.TimeoutExpired:
            raise AssertionError(f"a launch ran past {timeout} s\n{self.tails()}") from None

    def kill(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
        for p in self.procs:
            p.wait()
        for f in self.files:
            f.close()


def _finish(*launches: _Launch) -> None:
    """Wait for every launch (killing whatever is left, whatever happens); each
    of their processes must exit with status 0."""
    try:
        rcs = [launch.wait() for launch in launches]
    finally:
        for launch in launches:
            launch.kill()
    for launch, rc in zip(launches, rcs):
        assert rc == [0] * len(rc), f"exit statuses {rc}\n{launch.tails()}"


def _chunks_equal(a: pathlib.Path, b: pathlib.Path) -> None:
    """Every chunk of ``a`` and ``b``, every stored column, byte for byte."""
    ca, cb = _store.load_chunks(a), _store.load_chunks(b)
    assert [e["file"] for e, _ in ca] == [e["file"] for e, _ in cb]
    for (e, x), (_, y) in zip(ca, cb):
        assert sorted(x) == sorted(y), e["file"]
        for k in x:
            assert x[k].dtype == y[k].dtype and x[k].shape == y[k].shape, (e["file"], k)
            assert x[k].tobytes() == y[k].tobytes(), f"{e['file']}: column {k} differs"


def _summary_without_timing(path: pathlib.Path) -> dict:
    body = json.loads((path / "summary.json").read_text())
    body.pop("timing")
    return body


def test_distributed_flags_are_checked_before_anything_starts(tmp_path, monkeypatch, capsys):
    f = tmp_path / "tiny.toml"
    f.write_text(TOML)
    out = tmp_path / "out"
    assert sweep.sweep_main([str(f), "--out", str(out), "--num-processes", "2", "--process-id", "2"]) == 2
    assert "--process-id must be in 0 .. N-1" in capsys.readouterr().err
    monkeypatch.setenv("MRMJAX_NUM_PROCESSES", "two")
    assert sweep.sweep_main([str(f), "--out", str(out)]) == 2
    assert "MRMJAX_NUM_PROCESSES" in capsys.readouterr().err
    assert not out.exists()


def test_how_a_sweep_is_launched_is_not_in_its_digest(tmp_path):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(TOML)
    b.write_text(TOML.replace('n_agents = 3', 'n_agents = 3\ndistributed = true'))
    assert parse_sweep(b)["distributed"] and parse_sweep(a).digest == parse_sweep(b).digest


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The one-process run of the file, in this process (``mrmjax sweep``'s
    entry point; its program, under the suite's settings, is the one each
    launch's process 0 then loads from the compilation cache)."""
    root = tmp_path_factory.mktemp("multiprocess")
    (root / "tiny.toml").write_text(TOML)
    assert sweep.sweep_main([str(root / "tiny.toml"), "--out", str(root / "one"), "--quiet"]) == 0
    return root


@pytest.mark.slow  # runs in `make test`
def test_two_processes_killed_mid_sweep_then_resumed_give_the_one_process_results(reference):
    """Two processes from the start, SIGKILL of process 1 once the store lists
    a chunk (process 0 is left a moment to notice, then killed as well, as a
    scheduler would), then both restarted with ``--resume``: every scenario
    once, on both processes' devices, reported by process 0 only, and the
    one-process run's bits, the chunks written before the kill (two
    processes, uninterrupted so far) and those after it alike."""
    root = reference
    toml, out = root / "tiny.toml", root / "killed"
    launch = _Launch(toml, out, 2, root / "log-killed")
    try:
        deadline = time.monotonic() + TIMEOUT
        while not (m := _store.read_manifest(out) if (out / _store.MANIFEST).is_file() else None) or not m["chunks"]:
            assert time.monotonic() < deadline, f"no chunk within {TIMEOUT} s\n{launch.tails()}"
            assert all(p.poll() is None for p in launch.procs), f"a process ended early\n{launch.tails()}"
            time.sleep(0.005)
        os.kill(launch.procs[1].pid, signal.SIGKILL)
        time.sleep(0.5)  # process 0 meets the dead peer at its next collective (and must not write then)
    finally:
        launch.kill()
    listed = sorted(_store.read_manifest(out)["chunks"])
    assert 1 <= len(listed) < N_CHUNKS, f"the kill did not land mid-sweep: {listed}"

    resumed = _Launch(toml, out, 2, root / "log-resumed", "--resume")
    _finish(resumed)
    m = _store.read_manifest(out)
    assert sorted(m["chunks"]) == [s["name"] for s in sweep.plan(parse_sweep(toml))]
    assert sorted(p.name for p in (out / _store.CHUNK_DIR).iterdir()) == sorted(f"{c}.npz" for c in m["chunks"])
    index = np.concatenate([c["index"] for _, c in _store.load_chunks(out)])
    assert np.array_equal(np.sort(index), np.arange(16)) and index.size == 16  # each scenario exactly once
    timing = json.loads((out / "summary.json").read_text())["timing"]
    assert timing["scenarios_run"] == 16 - 2 * len(listed), timing  # the chunks already listed were not run again
    assert len(set(timing["devices"])) == 2, timing  # both processes' devices
    assert "16/16 scenarios" in resumed.text(0, "out") and "scenarios;" not in resumed.text(1, "out")  # process 0 reports
    _chunks_equal(root / "one", out)
    assert _summary_without_timing(root / "one") == _summary_without_timing(out)


@pytest.mark.slow  # runs in `make test`
def test_a_bad_start_stops_every_process(reference):
    """Process 1 given another sweep file, or process 0 unable to open --out
    (a sweep is there and --resume is missing): every process exits with
    status 2 and says why, before anything compiles; none is left waiting."""
    root = reference
    (root / "other.toml").write_text(TOML.replace("seed = 3", "seed = 4"))
    shutil.copytree(root / "one", root / "taken")  # a sweep is there (a copy: the reference stays untouched)
    mixed = _Launch([root / "tiny.toml", root / "other.toml"], root / "mixed", 2, root / "log-mixed")
    try:
        taken = _Launch(root / "tiny.toml", root / "taken", 2, root / "log-taken")
    except BaseException:
        mixed.kill()
        raise
    try:
        rcs = [mixed.wait(60), taken.wait(60)]
    finally:
        mixed.kill()
        taken.kill()
    assert rcs == [[2, 2], [2, 2]], f"{rcs}\n{mixed.tails()}\n{taken.tails()}"
    for i in (0, 1):
        assert "processes [1] run a different sweep file than process 0" in mixed.text(i), mixed.tails()
    assert "already holds a sweep" in taken.text(0) and "process 0 could not open --out" in taken.text(1)
    assert not (root / "mixed" / _store.MANIFEST).exists() or sorted(_store.read_manifest(root / "mixed")["chunks"]) == []
