"""A law from a file (docs/laws.md, "A law from a file"): ``controller =
"my_law.py:MyLaw"`` in a scenario, a sweep and a tuning file, and
:func:`mrmjax.laws.load_law`; the errors, raised before anything compiles;
the example law (examples/my_law.py) run continuous, sampled at 1 kHz, over 16
initial states, through a sweep, and under the tuner's gradient, on tiny
horizons (one program per mode)."""

import os
import pathlib
import re
import runpy
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import mrmjax
import mrmjax.sweep
from mrmjax import laws
from mrmjax.quantity import tracking_error

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "my_law.py"
SCENARIO = ROOT / "examples" / "my_law.toml"
SPEC = f"{EXAMPLE}:AdaptivePD"
HORIZON, SAVE = 0.05, 0.01  # the tiny runs': examples/my_law.toml's RK4 at 1 ms

#: A law file's header and a working law, which the error cases below break one piece at a time.
HEADER = "import dataclasses\nfrom mrmjax import laws\n"
GOOD = '''
@dataclasses.dataclass(frozen=True)
class Damper(laws.Law):
    name = "damper"
    gain_names = ("kd",)
    messages = {"X": 0}
    initial = ("ahat_k",)

    def init(self, model, gains, given, inputs, shared):
        return {}

    def message_values(self, model, gains, inputs, state):
        return {"X": inputs.x}

    def rates(self, model, gains, inputs, state, shared):
        return laws.Out(rates={}, tau=-gains.kd * inputs.qd)
'''


def _write(folder: pathlib.Path, body: str, name: str = "law.py") -> pathlib.Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    path.write_text(HEADER + textwrap.dedent(body))
    return path


def _toml(folder: pathlib.Path, text: str, name: str = "scenario.toml") -> pathlib.Path:
    path = folder / name
    path.write_text(textwrap.dedent(text))
    return path


#: (file body, class, what the LawError says)
BROKEN = {
    "import": ("x = 1\nraise RuntimeError('boom\\nsecond line')\n", "Damper",
               r"importing '.*law.py' failed \(line 4\): RuntimeError: boom$"),
    "syntax": ("def f(:\n", "Damper", r"importing '.*law.py' failed \(line 3\): SyntaxError: "),
    "no class": (GOOD, "Dampr", r"has no class 'Dampr'; its laws are Damper"),
    "not a law": (GOOD + "\nclass Plain:\n    pass\n", "Plain", r"Plain in '.*' is not a subclass of mrmjax.laws.Law"),
    "not frozen": (GOOD + "\nclass Loose(Damper):\n    name = 'loose'\n", "Loose",
                   r"Loose in .* is not a frozen dataclass: decorate it with @dataclasses.dataclass\(frozen=True\)"),
    "no rates": (GOOD.replace("def rates", "def rate"), "Damper", r"it defines no rates\(\)"),
    "no messages": (GOOD.replace("def message_values", "def messages_values"), "Damper",
                    r"it broadcasts X but defines no message_values"),
    "gain string": (GOOD.replace('("kd",)', '"kd"'), "Damper", r"gain_names must be a tuple of strings, got 'kd'"),
    "order": (GOOD.replace('{"X": 0}', '{"X": 3}'), "Damper", r"messages\['X'\] = 3: the order .* 0 \(X0\), 1"),
    "messages list": (GOOD.replace('{"X": 0}', '["X"]'), "Damper", r"messages must be a dict of message name to order"),
    "reads": (GOOD.replace('    messages', '    reads = ("q", "tau")\n    messages'), "Damper",
              r"reads has 'tau', which is not one of q, qd, X, Xd"),
    "needs": (GOOD.replace('    messages', '    needs = ("v",)\n    messages'), "Damper",
              r"it needs the estimator output 'v', and a law from a file runs alone"),
    "defaults": (GOOD.replace('    messages', '    default_gains = {"kp": 1.0}\n    messages'), "Damper",
                 r"default_gains names 'kp', which is not in gain_names \('kd',\)"),
    "arguments": (GOOD.replace('    name = "damper"', '    width: float\n    name = "damper"'), "Damper",
                  r"Damper\(\) failed: TypeError: .*width.*; a law from a file is built with no arguments"),
    "unhashable": (GOOD.replace('    name = "damper"', '    taps: list = dataclasses.field(default_factory=list)\n'
                                '    name = "damper"'), "Damper",
                   r"Damper in .* is not hashable \(TypeError: unhashable type: 'list'\)"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_a_broken_law_file_is_a_clear_error(case, tmp_path):
    body, cls, message = BROKEN[case]
    path = _write(tmp_path / case.replace(" ", "_"), body)
    with pytest.raises(laws.LawError, match=message) as err:
        laws.load_law(f"{path}:{cls}")
    assert "second line" not in str(err.value)
    # The same from a scenario, as a ScenarioError naming the key.
    with pytest.raises(mrmjax.ScenarioError, match=r"^controller: .*" + message.lstrip("^")):
        mrmjax.load_scenario("sim2", overrides={"controller": f"{path}:{cls}"})


def test_missing_file_class_and_form(tmp_path):
    with pytest.raises(laws.LawError, match=r"'nowhere.py:X': no file '.*nowhere.py' \(a relative path is relative"):
        laws.load_law("nowhere.py:X", base_dir=tmp_path)
    toml = _toml(tmp_path, 'extends = "sim2"\ncontroller = "missing.py:Law"\n')
    with pytest.raises(mrmjax.ScenarioError, match=rf"controller: '{re.escape(str(tmp_path))}/missing.py:Law': no file"):
        mrmjax.load_scenario(toml)
    with pytest.raises(laws.LawError, match=r"'law.py' names no class: write 'path/to/file.py:ClassName'"):
        laws.load_law("law.py")
    with pytest.raises(mrmjax.ScenarioError, match=r"controller = 'c30' is unknown; choose one of .*, or a "
                                                    r"law of your own, 'my_law.py:MyLaw'"):
        mrmjax.load_scenario("sim2", overrides={"controller": "c30"})


def test_gains_are_the_file_laws_own(tmp_path):
    law = laws.load_law(SPEC)
    assert law.gain_names == ("kp", "kv", "kd", "gamma") and law.default_gains == {"gamma": 0.5}
    # Extending sim2 keeps none of (29)'s gains; gamma from the law's default.
    sc = mrmjax.load_scenario(SCENARIO)
    assert sc.params.law == law and sc.config["controller"] == SPEC
    assert {k: float(v) for k, v in sc.params.gains.items()} == {"kp": 100.0, "kv": 20.0, "kd": 2.0, "gamma": 0.5}
    assert "vhat" not in sc.state0.fields and sc.state0.ahat_k.shape == (4, 2)
    with pytest.raises(mrmjax.ScenarioError, match=r"unknown key 'gains.k4': adaptive_pd has no gain 'k4'; its gains "
                                                    r"are kp, kv, kd, gamma"):
        mrmjax.load_scenario(SCENARIO, overrides={"gains": {"k4": 1.0}})
    bare = _toml(tmp_path, f'extends = "sim2"\ncontroller = "{SPEC}"\n[gains]\nkp = 1.0\nkd = 1.0\n')
    with pytest.raises(mrmjax.ScenarioError, match=r"gains.kv is missing: adaptive_pd needs every one of kp, kv, kd"):
        mrmjax.load_scenario(bare)
    # Back to a paper's law from a file law's scenario: its gains only, not the file law's.
    back = _toml(tmp_path, f'extends = "{SCENARIO}"\ncontroller = "c29"\n[gains]\n'
                 + "".join(f"{k} = {v}\n" for k, v in dict(k1=2, k2=8, k3=5, k4=5, alpha=20, gamma1=3, gamma2=0.05).items()),
                 "back.toml")
    assert sorted(mrmjax.load_scenario(back).params.gains) == sorted(("k1", "k2", "k3", "k4", "alpha", "gamma1", "gamma2"))


def test_paths_are_relative_to_the_file_that_names_them(tmp_path, monkeypatch):
    """A scenario's law file is relative to the scenario file (also through
    extends from another folder); an override's and load_law's to the working
    directory or base_dir; two files of one name in two folders are two laws."""
    a, b = tmp_path / "a", tmp_path / "b"
    _write(a, GOOD)
    _write(b, GOOD.replace('"damper"', '"damper_b"').replace('("kd",)', '("kd", "kq")'))
    _toml(b, 'extends = "sim2"\ncontroller = "law.py:Damper"\n[gains]\nkd = 1.0\nkq = 2.0\n', "parent.toml")
    child = _toml(a, 'extends = "../b/parent.toml"\nhorizon = 1.0\n', "child.toml")
    own = _toml(a, 'extends = "../b/parent.toml"\ncontroller = "law.py:Damper"\n[gains]\nkd = 3.0\n', "own.toml")
    monkeypatch.chdir(tmp_path)  # neither folder
    assert mrmjax.load_scenario(child).params.law.name == "damper_b"  # b's law, relative to b's file
    sc = mrmjax.load_scenario(own)  # a's law, relative to a's file; b's gains dropped (kq is not a's)
    assert sc.params.law.name == "damper" and {k: float(v) for k, v in sc.params.gains.items()} == {"kd": 3.0}
    la, lb = laws.load_law("law.py:Damper", base_dir=a), laws.load_law("b/law.py:Damper")
    assert type(la).__module__ != type(lb).__module__ and la != lb and lb.gain_names == ("kd", "kq")
    sc = mrmjax.load_scenario("sim2", overrides={"controller": "a/law.py:Damper", "gains": {"kd": 1.0}})
    assert sc.params.law == la


def test_a_file_is_loaded_once_per_modification(tmp_path):
    path = _write(tmp_path, GOOD)
    first, again = laws.load_law(f"{path}:Damper"), laws.load_law(f"{path}:Damper")
    assert type(first) is type(again) and first == again and hash(first) == hash(again)
    path.write_text(HEADER + GOOD.replace('("kd",)', '("kd", "ki")'))
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    changed = laws.load_law(f"{path}:Damper")
    assert changed.gain_names == ("kd", "ki") and changed != first
    assert laws.resolve(f"{path}:Damper") == changed  # the registry's resolve takes a law file too


# -- the example law, run ----------------------------------------------------------------------------------
def _jac(q, l1, l2):
    s1, c1, s12, c12 = np.sin(q[:, 0]), np.cos(q[:, 0]), np.sin(q.sum(1)), np.cos(q.sum(1))
    l1, l2 = np.broadcast_to(l1, s1.shape), np.broadcast_to(l2, s1.shape)
    return np.stack([np.stack([-l1 * s1 - l2 * s12, -l2 * s12], -1), np.stack([l1 * c1 + l2 * c12, l2 * c12], -1)], 1)


def _by_hand(p, q, qd, ahat_k, t):
    """AdaptivePD's torque and dâ_k/dt in NumPy (the planar arm, spec section 2)."""
    a, b = np.asarray(p.graph.adjacency), np.asarray(p.graph.leader_access)
    l1, l2 = np.asarray(p.a_k).T
    x = np.stack([l1 * np.cos(q[:, 0]) + l2 * np.cos(q.sum(1)), l1 * np.sin(q[:, 0]) + l2 * np.sin(q.sum(1))], -1)
    x = x + np.asarray(p.base)
    xd = np.einsum("nij,nj->ni", _jac(q, l1, l2), qd)
    x0, xd0 = (np.asarray(v) for v in p.leader.derivatives(t, 1))
    lap = lambda m, m0: a.sum(1)[:, None] * m - a @ m + b[:, None] * (m - m0)
    g = {k: float(v) for k, v in p.gains.items()}
    pull = g["kp"] * lap(x, x0) + g["kv"] * lap(xd, xd0)
    tau = -np.einsum("nij,ni->nj", _jac(q, ahat_k[:, 0], ahat_k[:, 1]), pull) - g["kd"] * qd
    w = qd.sum(1)
    yk = np.stack([np.stack([-np.sin(q[:, 0]) * qd[:, 0], -np.sin(q.sum(1)) * w], -1),
                   np.stack([np.cos(q[:, 0]) * qd[:, 0], np.cos(q.sum(1)) * w], -1)], 1)
    dak = -g["gamma"] * np.einsum("nij,ni->nj", yk, np.einsum("nij,nj->ni", yk, ahat_k) - xd)
    return tau, dak


@pytest.fixture(scope="module")
def example():
    return mrmjax.load_scenario(SCENARIO, overrides={"horizon": HORIZON, "save_every": SAVE})


def test_the_example_law_runs_continuous_and_as_a_script(example, capsys, monkeypatch):
    sc = example
    p, s0 = sc.params, sc.state0
    assert mrmjax.implementation(p) is None and sc.integrator == mrmjax.RK4(dt=1e-3)
    rng = np.random.default_rng(5)
    q, qd = np.asarray(s0.q) + 0.2 * rng.standard_normal((4, 2)), rng.uniform(-1, 1, (4, 2))
    ahat_k = np.asarray(s0.ahat_k) * (1 + 0.1 * rng.standard_normal((4, 2)))
    d, aux = mrmjax.evaluate(p, s0.replace(q=jnp.asarray(q), qd=jnp.asarray(qd), ahat_k=jnp.asarray(ahat_k)),
                             jnp.asarray(0.3))
    tau, dak = _by_hand(p, q, qd, ahat_k, 0.3)
    np.testing.assert_allclose(np.asarray(aux.tau), tau, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.asarray(d.ahat_k), dak, rtol=1e-12, atol=1e-12)
    sol = mrmjax.simulate(p, s0, sc.horizon, save_every=sc.save_every, integrator=sc.integrator)
    assert not bool(sol.health.nonfinite) and "ahat_k" in sol.ys and "vhat" not in sol.ys
    tau0, _ = _by_hand(p, np.asarray(s0.q), np.asarray(s0.qd), np.asarray(s0.ahat_k), 0.0)
    np.testing.assert_allclose(np.asarray(sol.ys["tau"][0]), tau0, rtol=1e-12, atol=1e-12)
    assert float(jnp.max(jnp.abs(sol.ys["ahat_k"][-1] - sol.ys["ahat_k"][0]))) > 1e-6  # it adapts
    # The script (python examples/my_law.py), on the same program.
    monkeypatch.setattr(sys, "argv", [str(EXAMPLE), "--horizon", str(HORIZON), "--save-every", str(SAVE)])
    runpy.run_path(str(ROOT / "examples" / "my_law.py"), run_name="__main__")
    out = capsys.readouterr().out
    err = tracking_error(sol.ys)
    assert f"{err[-1]:.3g} m at t = {HORIZON:g} s" in out and "adaptive PD consensus" in out


def test_the_example_law_runs_sampled_at_1_khz(example):
    sc = mrmjax.load_scenario(SCENARIO, overrides={"horizon": HORIZON, "save_every": SAVE, "implementation": {
        "control_period": 1e-3, "substeps": 2, "delay": 1, "loss": 0.1, "noise_dX": 1e-3, "seed": 3}})
    assert sc.params.sampling.period == 1e-3
    sol = mrmjax.simulate(sc.params, sc.state0, sc.horizon, save_every=sc.save_every)
    assert not bool(sol.health.nonfinite)
    cont = mrmjax.simulate(example.params, example.state0, HORIZON, save_every=SAVE, integrator=example.integrator)
    gap = np.max(np.abs(np.asarray(sol.ys["X"][-1] - cont.ys["X"][-1])))
    assert 0 < gap < 1e-2  # the digital controller is near the continuous one, not equal to it


def test_the_example_law_runs_over_16_initial_states(example):
    sc = example
    rng = np.random.default_rng(11)
    qs = jnp.asarray(np.asarray(sc.state0.q)[None] + 0.1 * rng.standard_normal((16, 4, 2)))
    qs = qs.at[0].set(sc.state0.q)
    states = jax.vmap(lambda q: mrmjax.initial_state(sc.params, q, sc.state0.qd, ahat_k=sc.state0.ahat_k))(qs)
    batch = jax.jit(lambda s: mrmjax.rollout_batch(sc.params, s, HORIZON, save_every=SAVE, integrator=sc.integrator))(
        states)
    assert batch.ys["X"].shape[:2] == (16, round(HORIZON / SAVE) + 1) and bool(jnp.all(jnp.isfinite(batch.ys["X"])))
    one = mrmjax.simulate(sc.params, sc.state0, HORIZON, save_every=SAVE, integrator=sc.integrator)
    np.testing.assert_allclose(np.asarray(batch.ys["X"][0]), np.asarray(one.ys["X"]), rtol=1e-10, atol=1e-12)
    assert float(jnp.std(batch.final.q[:, 0, 0])) > 1e-3  # 16 different rollouts


def test_a_sweep_names_a_law_file(tmp_path):
    """A sweep file's law file is relative to it; it draws the law's gains
    only (gamma from its default); it runs, and each process of a
    multi-process sweep loads the law by its path."""
    folder = tmp_path / "sweeps"
    folder.mkdir()
    (folder / "my_law.py").write_text(EXAMPLE.read_text())
    sweep = _toml(folder, f"""
        name = "tiny"
        controller = "my_law.py:AdaptivePD"
        n_scenarios = 4
        chunk_size = 4
        device_batch = 4
        n_agents = 3
        horizon = {HORIZON}
        save_every = {SAVE}
        [gains]
        kp = [20.0, 40.0]
        kv = 10.0
        kd = 2.0
        """, "sweep.toml")
    spec = mrmjax.sweep.parse_sweep(sweep)
    assert spec["controller"] == f"{folder / 'my_law.py'}:AdaptivePD"
    assert spec.gains == {"kp": (20.0, 40.0), "kv": (10.0, 10.0), "kd": (2.0, 2.0), "gamma": (0.5, 0.5)}
    with pytest.raises(mrmjax.sweep.SweepError, match=r"gains.k4: adaptive_pd has no such gain"):
        mrmjax.sweep.parse_sweep(_toml(folder, sweep.read_text() + "k4 = 1.0\n", "bad.toml"))
    with pytest.raises(mrmjax.sweep.SweepError, match=r"controller: '.*nope.py:AdaptivePD': no file"):
        mrmjax.sweep.parse_sweep(_toml(folder, sweep.read_text().replace("my_law.py", "nope.py"), "nope.toml"))
    body = mrmjax.sweep.run_sweep(spec, tmp_path / "run")
    cols = mrmjax.sweep.load_columns(tmp_path / "run")
    assert len(cols["final_error"]) == 4 and np.all(np.isfinite(cols["final_error"]))
    assert np.all(np.isnan(cols["observer_error"])) and np.all(np.isfinite(cols["ahat_k_error"]))
    assert len(set(np.round(cols["gain_kp"], 9))) == 4 and np.all(cols["gain_gamma"] == 0.5)
    assert "gain_k4" not in cols and body["n_complete"] == 4
    # Another process, from another directory, parses the sweep file and loads the law by its path.
    code = ("import mrmjax.sweep, mrmjax.laws as L, sys; s = mrmjax.sweep.parse_sweep(sys.argv[1]); "
            "print(L.resolve(s['controller']).name, type(L.resolve(s['controller'])).__module__)")
    out = subprocess.run([sys.executable, "-c", code, str(sweep)], cwd=tmp_path, capture_output=True, text=True,
                         env={**os.environ, "JAX_PLATFORMS": "cpu", "JAX_ENABLE_X64": "1"}, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split()[0] == "adaptive_pd" and out.stdout.split()[1].startswith("mrmjax_law_file_my_law_")


def test_the_tuner_tunes_a_gain_the_law_names():
    from mrmjax import tune

    raw = {"scenario": str(SCENARIO), "tune": ["kp"], "horizon": 0.1, "save_every": SAVE,
           "objective": {"lemma3": 0.0}, "optimizer": {"batch": 2}}
    cfg = tune.load_config(raw)
    assert cfg.tune == ("kp",) and cfg.base.params.law.name == "adaptive_pd"
    with pytest.raises(tune.TuneError, match=r"tune: 'k4' is not a gain of adaptive_pd; choose from kp, kv, kd, gamma"):
        tune.load_config({**raw, "tune": ["k4"]})
    with pytest.raises(tune.TuneError, match=r"objective.lemma3 .* adaptive_pd does not have"):
        tune.load_config({**raw, "objective": {"lemma3": 1.0}})
    params = cfg.base.params
    states = tune.draw_states(cfg, params, jax.random.PRNGKey(0), 2)
    assert "vhat" not in states.fields and float(jnp.std(states.q[:, 0, 0])) > 0
    loss = tune.make_loss(cfg, 0.1, mrmjax.RK4(dt=2e-3), save_every=SAVE)
    value_and_grad = jax.jit(jax.value_and_grad(lambda th: loss(th, states)[0]))
    theta = {"kp": jnp.log(params.gains["kp"])}
    f0, g = value_and_grad(theta)
    h = 1e-4
    fd = (value_and_grad({"kp": theta["kp"] + h})[0] - value_and_grad({"kp": theta["kp"] - h})[0]) / (2 * h)
    assert float(g["kp"]) == pytest.approx(float(fd), rel=1e-5) and float(g["kp"]) != 0.0
    opt = optax.adam(0.1)
    upd, _ = opt.update(g, opt.init(theta))
    assert float(value_and_grad(optax.apply_updates(theta, upd))[0]) < float(f0)  # one Adam step lowers the loss
