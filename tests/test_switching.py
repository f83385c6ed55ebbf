"""Switching graphs (spec section 10): a schedule of graphs with switch times,
or random switching among a set with a minimum dwell time."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax._scenario import ScenarioError

SAVE, DT, HALF = 0.01, 1e-3, 0.05
RING = {"edges": [[1, 2], [2, 3], [3, 4], [4, 1]], "leader_access": [3, 4]}  # sim1a's graph (a)
PATH = {"edges": [[1, 2], [2, 3], [3, 4], [1, 3, 0.5]], "leader_access": [1], "leader_weight": 2.0}


def _scenario(graph, **over):
    """Simulation 1 (observer alone) with the smooth sign (a unique solution,
    so two rollouts chained at a switch agree with one to round-off)."""
    return mrmjax.load_scenario("sim1a", overrides={"graph": graph, "observer": {"sign_eps": 0.05}, **over})


def _shifted(params, t):
    """The same leader seen from a clock started at ``t``."""
    lead = params.leader
    return params.replace(leader=dataclasses.replace(lead, phase=lead.phase + lead.omega * t))


def _rk4(horizon):
    return jax.jit(lambda p, s: mrmjax.rollout(p, s, horizon, save_every=SAVE, integrator=mrmjax.RK4(dt=DT)))


@pytest.fixture(scope="module")
def runs():
    return _rk4(HALF), _rk4(2 * HALF)


def _assert_same_bits(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x, y)


def test_switch_lands_at_its_time(runs):
    """Ring until 0.05 s, then the path: the samples up to and including 0.05 s
    are the ring's bit for bit; after it, those of a second rollout started
    from the ring's state at 0.05 s on the path, to round-off, and not those
    of staying on the ring."""
    half, full = runs
    ring, path = _scenario(RING), _scenario(PATH)
    sw = _scenario({"schedule": [RING, {"start": HALF, **PATH}]})
    np.testing.assert_array_equal(sw.params.graph.times, [HALF])
    got = full(sw.params, sw.state0)
    first = half(ring.params, ring.state0)
    _assert_same_bits(jax.tree.map(lambda a: a[:6], got.ys), first.ys)
    second = half(_shifted(path.params, HALF), first.final)
    stay = half(_shifted(ring.params, HALF), first.final)
    for k in ("vhat", "X0", "Xd0"):
        np.testing.assert_allclose(got.ys[k][5:], second.ys[k], rtol=1e-12, atol=1e-12, err_msg=k)
    np.testing.assert_allclose(got.final.xi, second.final.xi, rtol=1e-12, atol=1e-12)
    assert np.abs(np.asarray(got.ys["vhat"][6]) - np.asarray(stay.ys["vhat"][1])).max() > 1e-4


def test_one_graph_schedule_is_the_fixed_graph(runs):
    half, _ = runs
    fixed, one = _scenario(RING), _scenario({"schedule": [RING]})
    assert isinstance(one.params.graph, mrmjax.SwitchingGraph) and one.params.graph.times.shape == (0,)
    _assert_same_bits(half(one.params, one.state0), half(fixed.params, fixed.state0))


def test_random_switching_is_a_seeded_schedule():
    """Dwell times in [dwell, 2 dwell] rounded up to the save grid, each next
    graph another one of the set, the same draw for the same seed."""
    graph = {"switching": {"set": [RING, PATH, {**PATH, "leader_access": [2]}], "dwell": 0.033, "seed": 7}}
    a = _scenario(graph, horizon=2.0)
    b = _scenario(graph, horizon=2.0)
    c = _scenario({"switching": {**graph["switching"], "seed": 8}}, horizon=2.0)
    g = a.params.graph
    times = np.asarray(g.times)
    _assert_same_bits(g, b.params.graph)
    assert times.shape != c.params.graph.times.shape or np.any(times != np.asarray(c.params.graph.times))
    gaps = np.diff(np.r_[0.0, times])
    assert len(times) > 10 and np.all(gaps >= 0.04 - 1e-12) and np.all(gaps <= 0.07 + 1e-12)
    np.testing.assert_allclose(times / SAVE, np.round(times / SAVE), atol=1e-9)
    adj = np.asarray(g.adjacency).reshape(len(times) + 1, -1)
    acc = np.asarray(g.leader_access)
    assert all(np.any(adj[i] != adj[i + 1]) or np.any(acc[i] != acc[i + 1]) for i in range(len(times)))


@pytest.mark.parametrize("graph, match", [
    ({"schedule": [RING, {"start": 0.055, **PATH}]}, r"graph.schedule\[2\].start = 0.055 is not a multiple"),
    ({"schedule": [{"start": 0.1, **RING}]}, r"graph.schedule\[1\].start = 0.1: the first graph"),
    ({"schedule": [RING, {"start": 0.5, **PATH}, {"start": 0.3, **RING}]}, "must increase strictly"),
    ({"schedule": [RING, PATH]}, r"graph.schedule\[2\].start is missing"),
    ({"schedule": [RING, {"start": 30.0, **PATH}]}, r"inside \(0, horizon"),
    ({"schedule": [RING, {"start": 0.5, "edges": [[1, 2], [3, 4]], "leader_access": [1]}]},
     r"graph.schedule\[2\] is disconnected"),
    ({"schedule": [RING, {"start": 0.5, "edges": [[2, 1], [3, 2]], "directed": True, "leader_access": [1]}]},
     r"graph.schedule\[2\]: agents 4 are reached by no directed path"),
    ({"schedule": [RING, {"start": 0.5, **PATH, "dwell": 1.0}]}, r"unknown key 'graph.schedule\[2\].dwell'"),
    ({"switching": {"set": [RING], "dwell": 0.1}}, "at least 2 graphs"),
    ({"switching": {"set": [RING, PATH]}}, "dwell is missing"),
    ({"switching": {"set": [RING, PATH], "dwell": 0.1}, "schedule": [RING]}, "not both"),
])
def test_bad_schedules_rejected(graph, match):
    with pytest.raises(ScenarioError, match=match):
        _scenario(graph)


def test_check_reports_every_graph(tmp_path, capsys):
    from mrmjax import cli

    f = tmp_path / "switching.toml"
    f.write_text('extends = "sim1a"\n[graph]\nschedule = [{edges = [[1, 2], [2, 3], [3, 4], [4, 1]]}, '
                 '{start = 5.0, edges = [[1, 2], [2, 3], [3, 4]], leader_access = [4]}]\n')
    assert cli.main(["check", str(f)]) == 1
    out = capsys.readouterr().out
    lam_path = 2 - 2 * np.cos(np.pi / 9)  # the grounded path 1-2-3-4, leader at 4: 2 − 2 cos((2k − 1)π/(2N + 1))
    assert "[n/a] switching graph: 2 distinct graphs, 1 switches" in out
    assert "graph 1 of 2 (first in force at t = 0 s): undirected; Lemma 2" in out and "λmin(H) = 0.381966" in out
    assert (f"graph 2 of 2 (first in force at t = 5 s): undirected; Lemma 2: H = L + diag(b) positive definite, "
            f"λmin(H) = {lam_path:.6g}") in out
