"""The memory estimate and its budget (mrmjax._budget): refused before
anything compiles, in well under a second, with the estimate, the budget and
the fix; the estimate's pieces against the shapes the rollout really holds."""

from __future__ import annotations

import math
import pathlib
import time
import tomllib

import jax
import jax.numpy as jnp
import pytest

import mrmjax
from mrmjax import _budget, tune
from mrmjax._budget import BudgetError
from mrmjax.sweep import SweepError, parse_sweep

REPO = pathlib.Path(__file__).resolve().parents[1]


class _Compiles:
    """Counts XLA compilations while active (jax.monitoring)."""

    def __enter__(self):
        self.count = 0
        jax.monitoring.register_event_duration_secs_listener(self._listener)
        return self

    def _listener(self, event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            self.count += 1

    def __exit__(self, *exc):
        jax.monitoring.unregister_event_duration_listener(self._listener)


@pytest.mark.parametrize("body, match", [
    ("[implementation]\ncontrol_period = 1e-3\ndelay = 1e9\n",
     r"implementation.delay = 1000000000.0: 1e\+09 samples is longer than the horizon \(20 s = 20000 samples.*"
     r"ring buffer would hold about 358 GiB.*give at most 20000 samples"),
    ("horizon = 1e9\n", r"horizon = 1e\+09 s, save_every = 0.01 s: the run would hold about 93.1 TiB \(saved "
                        r"trajectory 1e\+11 saves × 512 B × 2 = 93.1 TiB.*above the memory budget of 1 GiB.*raise save_every"),
    ("save_every = 1e-9\n", r"horizon = 20 s, save_every = 1e-09 s: the run would hold about 18.6 TiB.*above the memory "
                            r"budget of 1 GiB"),
])
def test_the_files_that_ran_out_of_memory_are_refused_before_compiling(tmp_path, monkeypatch, body, match):
    """The run is not compiled: nothing compiles at all, once the eager
    conversions a parse makes (its jnp arrays) have been compiled by a first load."""
    mrmjax.load_scenario("sim2")
    monkeypatch.setenv(_budget.ENV, "1GiB")
    f = tmp_path / "big.toml"
    f.write_text('extends = "sim2"\n' + body)
    with _Compiles() as c:
        t0 = time.perf_counter()
        with pytest.raises(mrmjax.ScenarioError, match=match) as err:
            mrmjax.load_scenario(f)
        seconds = time.perf_counter() - t0
    assert c.count == 0 and seconds < 1.0
    assert "\n" not in str(err.value)


def test_record_and_ring_sizes_are_what_the_rollout_holds():
    """record_numbers against mrmjax.network._system.records, ring_numbers against
    the sampled rollout's Comms (shapes by jax.eval_shape: nothing compiles)."""
    from mrmjax.solvers._sampled import initial_comms, sense
    from mrmjax.network._system import messages, records

    sc = mrmjax.load_scenario("sim2", overrides={"implementation": {"tau_max": 5.0, "control_period": 1e-3,
                                                                     "delay": 7}})
    p, s, r = sc.params, sc.state0, sc.params.robot
    size = lambda tree: sum(math.prod(a.shape) for a in jax.tree.leaves(tree))
    rec = jax.eval_shape(lambda: records(p, s, jnp.zeros(()), s.q))
    assert size(rec) == _budget.record_numbers(4, r.n_x, r.n_q, r.n_d, r.n_k, tau_max=True) == 4 + 4 * 17
    bound = _budget.state_numbers(4, r.n_x, r.n_q, r.n_d, r.n_k)  # the largest of the paper's laws' states: (43)'s
    assert size(s) < bound and size(mrmjax.load_scenario("sim3").state0) == bound

    def comms():
        s0, x0, xd0 = sense(p, s, jnp.asarray(0, jnp.int32))
        return initial_comms(p.sampling, messages(p, s0, x0, xd0))

    assert p.sampling.buffer == 8 and size(jax.eval_shape(comms)) == _budget.ring_numbers(8, 4, r.n_x, "c29")


def test_a_small_budget_names_the_part_and_the_fix():
    with pytest.raises(BudgetError, match=r"saved trajectory 2001 saves × 512 B × 2 = 1.95 MiB.*budget of 1.91 MiB "
                                          r"\(--memory-budget / memory_budget\); raise save_every.*save_every ≥ 0.0103 s fits"):
        mrmjax.load_scenario("sim2", memory_budget="2MB")
    assert mrmjax.load_scenario("sim2", overrides={"save_every": 0.02}, memory_budget="2MB").save_every == 0.02
    with pytest.raises(BudgetError, match=r"delay ring buffers \(15001 samples\) = 5.49 MiB.*shorten implementation.delay"):
        mrmjax.load_scenario("sim2", overrides={"implementation": {"control_period": 1e-3, "delay": 15000}},
                             memory_budget="5MiB")
    with pytest.raises(BudgetError, match=r"graph.n_agents = 100000: .*give fewer agents"):
        mrmjax.load_scenario("sim2", overrides={"graph": {"n_agents": 100000}})
    with pytest.raises(BudgetError, match=r"2e\+10 control samples, more than the sampled rollout counts"):
        mrmjax.load_scenario("sim2", overrides={"implementation": {"control_period": 1e-9}})


def test_dwell_and_delay_against_the_horizon():
    sw = {"switching": {"set": [{"edges": [[1, 2], [2, 3], [3, 4], [4, 1]]}, {"edges": [[1, 2], [2, 3], [3, 4]]}]}}
    with pytest.raises(mrmjax.ScenarioError, match=r"graph.switching.dwell = 20 s is not shorter than the horizon"):
        mrmjax.load_scenario("sim2", overrides={"graph": sw | {"switching": sw["switching"] | {"dwell": 20.0}}})
    # A dwell far below the save interval switches at every save time (it looped forever before).
    sc = mrmjax.load_scenario("sim2", overrides={"horizon": 0.1, "graph": sw | {"switching": sw["switching"] | {
        "dwell": 1e-300}}})
    assert jnp.allclose(sc.params.graph.times, jnp.arange(1, 10) * 0.01)
    with pytest.raises(mrmjax.ScenarioError, match=r"implementation.leader_delay = \[0, 30000, 0, 0\]: 30000 samples"):
        mrmjax.load_scenario("sim2", overrides={"implementation": {"control_period": 1e-3,
                                                                   "leader_delay": [0, 30000, 0, 0]}})


def test_the_budget_from_a_flag_the_environment_or_the_memory(monkeypatch):
    assert [_budget.parse_size(v) for v in ("2GiB", "500MB", "1e9", 123, "1.5 kib")] == [2**31, 5 * 10**8, 10**9, 123,
                                                                                         1536]
    for bad in ("two", "-1GB", "1 parsec", 0, "nan"):
        with pytest.raises(BudgetError, match="is not a memory size"):
            _budget.parse_size(bad)
    monkeypatch.setenv(_budget.ENV, "3GB")
    assert _budget.memory_budget().bytes == 3e9 and _budget.memory_budget("1GB").bytes == 1e9
    monkeypatch.setenv(_budget.ENV, "lots")
    with pytest.raises(BudgetError, match="MRMJAX_MEMORY_BUDGET = 'lots' is not a memory size"):
        mrmjax.load_scenario("sim2")
    monkeypatch.delenv(_budget.ENV)
    avail = _budget.available_memory()
    assert avail > 0 and _budget.memory_budget().bytes == _budget.DEFAULT_FRACTION * avail


def test_sweeps_and_tuning_estimate_their_batches():
    raw = tomllib.loads((REPO / "examples" / "sweep.toml").read_text())
    with pytest.raises(SweepError, match=r"tracking records 2 scenarios × 2e\+08 saves × 72 B × 2 = 53.6 GiB") as err:
        parse_sweep(raw | {"horizon": 1e7}, memory_budget="1GiB")
    assert isinstance(err.value, BudgetError)
    with pytest.raises(SweepError, match=r"device_batch 32 × 2 devices.*tracking records 64 scenarios"):
        parse_sweep(raw | {"horizon": 1e6, "device_batch": 32, "chunk_size": 32}, memory_budget="1GiB", devices=2)
    t = tomllib.loads((REPO / "examples" / "tune.toml").read_text())
    with pytest.raises(tune.TuneError, match=r"training records 4 × 1e\+09 saves = 179 GiB") as err:
        tune.load_config(t | {"horizon": 1e7, "scenario": str(REPO / "examples" / t["scenario"])}, memory_budget="1GiB")
    assert isinstance(err.value, BudgetError)
