"""Scenario files: embedded defaults, extends, and every bad input rejected
with a message naming the key, before anything compiles."""

import math

import numpy as np
import pytest

import mrmjax
from mrmjax import ScenarioError


@pytest.mark.parametrize("name", mrmjax.BUILTIN)
def test_builtin_scenarios_load(name):
    sc = mrmjax.load_scenario(name)
    assert sc.name == name and sc.horizon == 20.0
    assert sc.params.n_agents == (5 if name == "sim1b" else 4)


def test_sim3_extends_sim2():
    s2, s3 = mrmjax.load_scenario("sim2"), mrmjax.load_scenario("sim3")
    assert s3.params.controller == "c43" and float(s3.params.gains.k5) == 10.0
    np.testing.assert_array_equal(s2.state0.q, s3.state0.q)
    np.testing.assert_allclose(s2.params.a_d, [[1.61, 0.6, 0.36]] * 4)


def test_initial_modified_reference():
    """q̇_mr(0) = Ĵ⁻¹(v̂ − k5 e) (spec section 5), and z(0) = X(0); k5 distinct
    from k6 and λ1 so that a swap shows."""
    sc = mrmjax.load_scenario("sim3", overrides={"gains": {"k5": 7.0, "k6": 13.0, "lambda1": 11.0}})
    p, s = sc.params, sc.state0
    x, _ = mrmjax.measure(p, s)
    np.testing.assert_allclose(s.z, x)
    e = mrmjax.consensus_error(p.graph, x, p.leader.derivatives(0.0, 0)[0])
    for i in range(3):  # agents 1-3 are away from the singularity
        expected = np.linalg.solve(p.robot.jacobian(s.q[i], s.ahat_k[i]), s.vhat[i] - 7.0 * e[i])
        np.testing.assert_allclose(s.qd_mr[i], expected, rtol=1e-10)


def test_file_with_extends(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text('extends = "sim2"\nname = "mine"\nhorizon = 1.0\n[gains]\nalpha = 50.0\n')
    sc = mrmjax.load_scenario(str(f))
    assert sc.name == "mine" and sc.horizon == 1.0 and float(sc.params.gains.alpha) == 50.0


@pytest.mark.parametrize("override, match", [
    ({"gains": {"alpha": -1.0}}, r"gains.alpha.*≥ 0"),
    ({"gains": {"kk": 1.0}}, r"unknown key 'gains.kk'"),
    ({"colour": "red"}, r"unknown key 'colour'"),
    ({"gains": {"k1": "two"}}, r"'gains.k1' must be a number"),
    ({"gains": {"k3": math.nan}}, r"gains.k3.*not finite"),
    ({"initial": {"q": [[0.0, 1.0]] * 3}}, r"initial.q.*shape \(4, 2\)"),
    ({"initial": {"vhat": [[0.0, math.nan]] * 4}}, r"initial.vhat.*not finite"),
    ({"initial": {"ahat_d": [1.0, 2.0]}}, r"initial.ahat_d.*shape"),
    ({"graph": {"leader_access": []}}, r"no agent has leader access"),
    ({"graph": {"leader_access": [7]}}, r"outside 1..4"),
    ({"graph": {"edges": [[1, 2], [3, 4]]}}, r"disconnected"),
    ({"graph": {"n_agents": 1, "edges": [], "leader_access": [1]}}, r"at least 2 agents"),
    ({"controller": "pid"}, r"controller = 'pid'"),
    ({"singularity": {"w0": 0.0}}, r"singularity.w0.*> 0"),
    ({"robot": {"l1": [1.0, 1.0]}}, r"robot.l1.*shape \(4,\)"),
    ({"robot": {"model": "scara"}}, r"robot.model"),
    ({"horizon": 1.005}, r"whole multiple"),
    ({"integrator": {"method": "rk4", "safety": 0.5}}, r"integrator.safety does not apply"),
    ({"integrator": {"method": "euler"}}, r"integrator.method"),
    ({"integrator": {"method": "rk4", "schedule": [[1.0, -1e-5]]}}, r"schedule"),
    ({"integrator": {"safety": 3.0}}, r"integrator.safety.*≤ 1"),
    ({"integrator": {"h_min": 1e-3}}, r"h_min must be below"),
    ({"robot": {"l1": True}}, r"robot.l1.*numbers"),
    ({"robot": {"l1": "1.0"}}, r"robot.l1.*numbers"),
    ({"initial": {"vhat": [["1", "2"]] * 4}}, r"initial.vhat.*numbers"),
    ({"initial": {"q": [[True, False]] * 4}}, r"initial.q.*numbers"),
])
def test_bad_inputs_rejected(override, match):
    with pytest.raises(ScenarioError, match=match):
        mrmjax.load_scenario("sim2", overrides=override)


def test_asymmetric_adjacency_rejected():
    adj = [[0, 1, 0, 0], [0, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0]]
    cfg = mrmjax.read_config("sim2")
    cfg["graph"].pop("edges")
    cfg["graph"]["adjacency"] = adj
    with pytest.raises(ScenarioError, match="not symmetric"):
        mrmjax.load_scenario(cfg)


def test_nan_in_toml_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('extends = "sim2"\n[gains]\nk4 = nan\n')
    with pytest.raises(ScenarioError, match="gains.k4"):
        mrmjax.load_scenario(str(f))


def test_indefinite_h_on_request():
    sc = mrmjax.load_scenario("sim2", overrides={"graph": {"leader_access": [], "allow_indefinite_h": True}})
    assert float(np.asarray(sc.params.graph.leader_access).sum()) == 0.0


def test_estimates_required_for_controllers():
    cfg = mrmjax.read_config("sim2")
    del cfg["initial"]["ahat_d"]
    with pytest.raises(ScenarioError, match="initial.ahat_d is missing"):
        mrmjax.load_scenario(cfg)


def test_relative_extends(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "base.toml").write_text('extends = "sim2"\nhorizon = 2.0\n')
    (tmp_path / "sub" / "child.toml").write_text('extends = "base.toml"\nname = "child"\n')
    sc = mrmjax.load_scenario(str(tmp_path / "sub" / "child.toml"))
    assert sc.horizon == 2.0 and sc.name == "child"


def test_missing_file():
    with pytest.raises(ScenarioError, match="neither an embedded name"):
        mrmjax.load_scenario("no_such_scenario")


def test_extends_cycle_is_named(tmp_path):
    (tmp_path / "a.toml").write_text('extends = "b.toml"\nname = "a"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\nname = "b"\n')
    with pytest.raises(ScenarioError, match="cycle"):
        mrmjax.load_scenario(str(tmp_path / "a.toml"))


def test_bad_toml_names_the_file(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text('extends = "sim2"\n[gains\nk4 = 5.0\n')
    with pytest.raises(ScenarioError, match=r"broken.toml: not valid TOML"):
        mrmjax.load_scenario(str(f))


def test_edges_and_adjacency_together_rejected():
    adj = (np.asarray(mrmjax.ring(4))).tolist()
    with pytest.raises(ScenarioError, match="exactly one of 'edges'"):
        mrmjax.load_scenario("sim2", overrides={"graph": {"adjacency": adj}})


@pytest.mark.parametrize("schedule", [[[1.0, 2.5e-5], [0.5, 1e-4]], [[1.0, 2.5e-5], [1.0, 1e-4]]])
def test_unsorted_schedule_rejected(schedule):
    with pytest.raises(ScenarioError, match="increasing t_end"):
        mrmjax.load_scenario("sim2", overrides={"integrator": {"method": "rk4", "schedule": schedule}})


def test_leader_weight_enters_h_and_the_consensus_term():
    """leader_weight = 2.5: b = 2.5 on the agents with access (3 and 4), so
    H = L + diag(0, 0, 2.5, 2.5) and the leader term of (9) is 2.5 (v̂_i − Ẋ0)."""
    sc = mrmjax.load_scenario("sim2", overrides={"graph": {"leader_weight": 2.5}})
    lap = np.array([[2, -1, 0, -1], [-1, 2, -1, 0], [0, -1, 2, -1], [-1, 0, -1, 2]], float)
    np.testing.assert_array_equal(mrmjax.h_matrix(sc.params.graph), lap + np.diag([0, 0, 2.5, 2.5]))
    z, z0 = np.arange(8.0).reshape(4, 2), np.array([0.5, -1.0])
    expected = lap @ z + np.array([0, 0, 2.5, 2.5])[:, None] * (z - z0)
    np.testing.assert_allclose(mrmjax.consensus_error(sc.params.graph, z, z0), expected, atol=1e-13)
    with pytest.raises(ScenarioError, match=r"leader_weight.*> 0"):
        mrmjax.load_scenario("sim2", overrides={"graph": {"leader_weight": -1.0}})


def test_initial_estimates_from_relative_errors():
    """``initial.ahat_*_error``: ``â = a (1 + e)``, a number for all or one entry
    per agent (a number or a vector); replaces the parent's ``ahat_*`` values."""
    sc = mrmjax.load_scenario("sim2", overrides={"initial": {"ahat_k_error": [0.1, [-0.2, 0.3], 0.0, -0.05],
                                                             "ahat_d_error": 0.5}})
    truth_k = np.array([1.0, 1.2])
    np.testing.assert_allclose(sc.state0.ahat_k, [truth_k * 1.1, truth_k * [0.8, 1.3], truth_k, truth_k * 0.95])
    np.testing.assert_allclose(sc.state0.ahat_d, [[1.61 * 1.5, 0.6 * 1.5, 0.36 * 1.5]] * 4)
    for bad, match in (({"ahat_k_error": [0.1, 0.2]}, r"initial.ahat_k_error must be a number or one entry per agent"),
                       ({"ahat_d_error": -1.0}, r"initial.ahat_d_error: a relative error ≤ −1"),
                       ({"ahat_k_error": [[0.1, 0.2, 0.3]] * 4}, r"initial.ahat_k_error\[0\]' must have shape \(2,\)")):
        with pytest.raises(ScenarioError, match=match):
            mrmjax.load_scenario("sim2", overrides={"initial": bad})


def test_directed_edges_mean_i_receives_from_j():
    """With directed = true, edge [i, j] sets A[i, j] only (i ← j); an
    unreached agent is named; each edge given both ways is the undirected graph."""
    g = {"directed": True, "edges": [[2, 1], [3, 2], [4, 3], [1, 4, 0.5]], "leader_access": [1]}
    sc = mrmjax.load_scenario("sim2", overrides={"graph": g})
    a = np.zeros((4, 4)); a[1, 0] = a[2, 1] = a[3, 2] = 1.0; a[0, 3] = 0.5
    np.testing.assert_array_equal(np.asarray(sc.params.graph.adjacency), a)
    with pytest.raises(ScenarioError, match=r"graph: agents 3, 4 are reached by no directed path"):
        mrmjax.load_scenario("sim2", overrides={"graph": {**g, "edges": [[2, 1], [4, 3], [3, 4]]}})
    und = mrmjax.load_scenario("sim2")
    both = [[int(i) + 1, int(j) + 1] for i, j in np.argwhere(np.asarray(und.params.graph.adjacency) > 0)]
    sc2 = mrmjax.load_scenario("sim2", overrides={"graph": {"directed": True, "edges": both}})
    np.testing.assert_array_equal(np.asarray(sc2.params.graph.adjacency), np.asarray(und.params.graph.adjacency))


def test_import_changes_no_jax_setting_and_float64_asks_for_it():
    """``import mrmjax`` leaves JAX's 64-bit mode as it was; a float64
    scenario without it is refused with the way to turn it on (a fresh
    process: this one has 64-bit mode on)."""
    import subprocess
    import sys

    code = ("import jax, mrmjax; assert not jax.config.jax_enable_x64\n"
            "try:\n    mrmjax.load_scenario('sim1a')\nexcept mrmjax.ScenarioError as e:\n    print(e)\n")
    env = {k: v for k, v in __import__("os").environ.items() if k != "JAX_ENABLE_X64"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "float64 needs JAX's 64-bit mode" in out.stdout and "jax.config.update('jax_enable_x64', True)" in out.stdout
