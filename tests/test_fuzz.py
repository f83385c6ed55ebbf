"""The parsers under mutation (hypothesis, fixed seed): the embedded scenarios,
the sweep and tuning example files with keys deleted, types changed, extreme
numbers (0, −1, 1e300, NaN, inf, huge integers), wrong shapes and unknown
tables. Every outcome is a loaded configuration whose memory estimate is
within the budget, or the project's own error (a ValueError subclass) with a
one-line message naming a key; never another exception, and never a parse
that allocates more than the budget (tracemalloc's peak, NumPy's arrays
included).

Parsing only: ``initial_state`` (a small jitted function that compiles per
static configuration) is replaced by a stand-in that checks the shapes it is
given, so that no example compiles; the real one is tested with the scenarios.
"""

from __future__ import annotations

import copy
import math
import pathlib
import tomllib
import tracemalloc

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings, strategies as st  # noqa: E402

import mrmjax  # noqa: E402
from mrmjax import _budget, _scenario, tune  # noqa: E402
from mrmjax.sweep import SCHEMA as SWEEP_SCHEMA, SweepError, parse_sweep  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parents[1]
#: The budget every example must stay within (the parse's peak and, when it loads, the run's estimate).
BUDGET = _budget.Budget(64 * 2**20, "the fuzzer's")

EXTREMES = [0, -1, 1e300, -1e300, math.nan, math.inf, -math.inf, 10**30, 2**63, 2**31, 1e9, 1e-300, 0.5,
            "x", True, [], [1.0], [[1.0, 2.0], [3.0]], [[1.0] * 3] * 3, [1e300] * 4, {}, {"unknown": 1},
            [{"a": 1}], [[10**30, 0], [0, 0]]]


def _paths(cfg, prefix=()):
    """Every key path of nested tables, and of tables inside lists (by index)."""
    for k, v in cfg.items():
        yield prefix + (k,)
        if isinstance(v, dict):
            yield from _paths(v, prefix + (k,))
        elif isinstance(v, list):
            for i, x in enumerate(v):
                if isinstance(x, dict):
                    yield from _paths(x, prefix + (k, i))


def _tables(cfg, prefix=()):
    yield prefix
    for k, v in cfg.items():
        if isinstance(v, dict):
            yield from _tables(v, prefix + (k,))


def _at(cfg, path):
    for k in path:
        cfg = cfg[k]
    return cfg


@st.composite
def mutated(draw, base: dict):
    """``(config, what was done)``: one to three mutations of ``base``."""
    cfg, done = copy.deepcopy(base), []
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(cfg))
        kind = draw(st.sampled_from(("delete", "replace", "replace", "replace", "unknown")))
        if kind == "unknown" or not paths:
            table = draw(st.sampled_from(list(_tables(cfg))))
            _at(cfg, table)[draw(st.sampled_from(("zzz", "extra_table")))] = draw(st.sampled_from(({"q": 1}, 1.0)))
            done.append(("unknown", table))
            continue
        path = draw(st.sampled_from(paths))
        parent = _at(cfg, path[:-1])
        if kind == "delete":
            parent.pop(path[-1]) if isinstance(parent, dict) else None
        else:
            parent[path[-1]] = copy.deepcopy(draw(st.sampled_from(EXTREMES)))
        done.append((kind, path))
    return cfg, done


def _key_words(schema: dict, out: set | None = None) -> set:
    out = set() if out is None else out
    for k, v in schema.items():
        out.add(k)
        if isinstance(v, dict):
            _key_words(v, out)
    return out


KEY_WORDS = _key_words(_scenario.SCHEMA) | _key_words(SWEEP_SCHEMA) | _key_words(tune.SCHEMA) | {"budget", "agents"}


def _judge(err: Exception, kinds: tuple, done) -> None:
    """The project's error, one line, naming a key (the one mutated, or one
    that its meaning depends on: initial.q when graph.n_agents changes)."""
    assert isinstance(err, kinds) and isinstance(err, ValueError), (done, repr(err))
    msg = str(err)
    assert "\n" not in msg and msg.strip(), (done, msg)
    assert any(w in msg for w in KEY_WORDS), (done, msg)


@pytest.fixture
def no_compile(monkeypatch):
    """``initial_state`` replaced by a stand-in that checks its arguments' shapes."""
    def initial_state(params, q, qd, vhat, ahat_k, ahat_d, t0=0.0):
        n, rob = params.n_agents, params.robot
        for a, width in ((q, rob.n_q), (qd, rob.n_q), (vhat, rob.n_x), (ahat_k, rob.n_k), (ahat_d, rob.n_d)):
            assert np.shape(a) == (n, width)
        return None

    monkeypatch.setattr(_scenario, "initial_state", initial_state)


def _within_budget(fn):
    """``fn()``'s outcome, asserting that the parse's peak allocation stays within :data:`BUDGET`."""
    tracemalloc.reset_peak()
    try:
        return fn(), None
    except Exception as err:  # noqa: BLE001: judged by the caller
        return None, err
    finally:
        assert tracemalloc.get_traced_memory()[1] <= BUDGET.bytes


@pytest.fixture
def traced():
    tracemalloc.start()
    yield
    tracemalloc.stop()


FUZZ = settings(derandomize=True, max_examples=80, deadline=None, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
SCENARIOS = {name: mrmjax.read_config(name) for name in mrmjax.EMBEDDED}
#: The serial arms' scenarios: each build of a mutated arm analyses its base parameters (about 0.5 s), so few examples.
SERIAL = ("planar2_generic", "spatial3", "mixed3", "ur5_team", "panda_team")


@FUZZ
@given(st.sampled_from([s for s in sorted(SCENARIOS) if s not in SERIAL]).flatmap(lambda name: mutated(SCENARIOS[name])))
def test_mutated_scenarios_load_or_say_why(no_compile, traced, case):
    _load_or_say_why(case)


@settings(FUZZ, max_examples=8)
@given(st.sampled_from(SERIAL).flatmap(lambda name: mutated(SCENARIOS[name])))
def test_mutated_serial_arm_scenarios_load_or_say_why(no_compile, traced, case):
    _load_or_say_why(case)


@pytest.mark.parametrize("where, value, match", [
    (("robot", "base_map", 0, "link2.m"), [1.0, 2.0], r"robot.base_map must be rows of K"),
    (("robot", "base_map", 0), [1.0, "x"], r"robot.base_map must be rows of K"),
    (("robot", "table", 0, "mass"), [1.0], r"robot.table\[1\].mass must be a number"),
    (("robot", "table", 2, "alpha"), "x", r"robot.table\[3\].alpha must be a number"),
    (("robot", "table", 1, "inertia"), [[1.0, 2.0], [3.0]], r"robot.table\[2\].inertia must be numbers"),
])
def test_what_the_fuzzer_found_in_a_dh_table(no_compile, where, value, match):
    """DH rows and base_map rows of the wrong kind raised TypeError or ValueError from the robot model."""
    cfg = copy.deepcopy(SCENARIOS["spatial3"])
    if "base_map" in where and "base_map" not in cfg["robot"]:
        cfg["robot"]["base_map"] = [{"link2.m": 1.0}]
    _at(cfg, where[:-1])[where[-1]] = value
    with pytest.raises(mrmjax.ScenarioError, match=match):
        mrmjax.load_scenario(cfg, memory_budget=BUDGET)


def _load_or_say_why(case):
    cfg, done = case
    sc, err = _within_budget(lambda: mrmjax.load_scenario(cfg, memory_budget=BUDGET))
    if err is not None:
        _judge(err, (mrmjax.ScenarioError,), done)
        return
    p = sc.params
    est = _budget.scenario_estimate(n=p.n_agents, robot=p.robot, controller=p.controller, itemsize=8,
                                    horizon=sc.horizon, save_every=sc.save_every, integrator=sc.integrator,
                                    tau_max=p.tau_max is not None, sampling=p.sampling)
    assert est.total <= BUDGET.bytes, done


SWEEPS = [tomllib.loads((REPO / "examples" / "sweep.toml").read_text())]


@FUZZ
@given(mutated(SWEEPS[0]))
def test_mutated_sweep_files_parse_or_say_why(no_compile, traced, case):
    cfg, done = case
    spec, err = _within_budget(lambda: parse_sweep(cfg, memory_budget=BUDGET))
    if err is not None:
        _judge(err, (SweepError,), done)
        return
    from mrmjax.sweep._config import memory_estimate
    assert memory_estimate(spec.config, spec.sizes, spec.robot, spec.implementation).total <= BUDGET.bytes, done


def _tune_file(path: pathlib.Path) -> dict:
    raw = tomllib.loads(path.read_text())
    beside = path.parent / raw["scenario"]
    if beside.is_file():  # as a dict, a relative scenario is not resolved against the file
        raw["scenario"] = str(beside)
    return raw


TUNES = [_tune_file(p) for p in [REPO / "examples" / "tune.toml", *sorted((REPO / "experiments" / "tune").glob("*.toml"))]
         if (p.parent / tomllib.loads(p.read_text())["scenario"]).is_file()
         or tomllib.loads(p.read_text())["scenario"] in mrmjax.EMBEDDED]


@FUZZ
@given(st.integers(0, len(TUNES) - 1).flatmap(lambda i: mutated(TUNES[i])))
def test_mutated_tune_files_load_or_say_why(no_compile, traced, case):
    cfg, done = case
    out, err = _within_budget(lambda: tune.load_config(cfg, memory_budget=BUDGET))
    if err is not None:
        _judge(err, (tune.TuneError,), done)
        return
    assert tune.memory_estimate(out).total <= BUDGET.bytes, done
