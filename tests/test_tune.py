"""Gain tuning: gradients against central finite differences per gain (float64),
the tuner's back-off and resume, the objective's terms, bad files."""

import dataclasses
import json
import pathlib
import runpy
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import _browser  # tests/_browser.py

import mrmjax
import mrmjax.cli
from mrmjax import tune

REPO = pathlib.Path(__file__).resolve().parents[1]

USED = {"c29": ["k1", "k2", "k3", "k4", "alpha", "gamma1", "gamma2"],
        "c43": ["k1", "k2", "k3", "k5", "k6", "alpha", "gamma1", "gamma3", "gamma4", "lambda1"]}


def _cfg(scenario="sim2", **kw):
    raw = {"scenario": scenario, "tune": USED["c43" if "sim3" in scenario else "c29"], "horizon": 0.002, "save_every": 0.001,
           "integrator": {"dt": 2e-5, "schedule": []},
           "objective": {"ise": 1.0, "effort": 1e-9, "terminal": 1.0, "itse": 1.0, "lemma3": 1.0},
           "optimizer": {"steps": 2, "batch": 2}}
    return tune.load_config(tune._merge(raw, kw))


DATA = pathlib.Path(__file__).parent / "data"


def gentle_cfg(scenario="sim2", path=None, **kw):
    """Tuning around a gentle start (tests/data/gentle_*.toml): RK4 at 1 ms is
    stable from t = 0, so 0.3 s, where every gain has acted, is cheap. Every
    objective term is on. tests/test_cli.py runs ``mrmjax tune`` on the same
    configuration, so its gradient program is this one (compiled once: the
    suite's compilation cache)."""
    return _cfg(str(path or DATA / f"gentle_{scenario}.toml"), horizon=0.3, save_every=0.01,
                integrator={"dt": 1e-3, "schedule": []},
                objective={"ise": 1.0, "effort": 1e-4, "terminal": 1.0, "itse": 1.0, "lemma3": 1.0,
                           "torque_excess": 1.0, "torque_limit": 100.0}, **kw)


@pytest.mark.parametrize("scenario", ["sim2", "sim3"])
def test_gradient_matches_finite_differences_per_gain(scenario):
    """The tuner's gradient (reverse mode through the checkpointed batch
    rollout: for (29) the batch-minor hot path) against central differences,
    gain by gain, over 0.3 s from a gentle start; the smallest gradient, k2's,
    is 1e-4 of the largest, and each must match to 1e-6."""
    cfg = gentle_cfg(scenario, optimizer={"steps": 2, "batch": 2, "gradient": "central", "smoothing": 1e-5})
    # The central differences are the tuner's own (optimizer.gradient = "central", on the
    # validation's forward program: tests/test_tune.py's end-to-end run's).
    states = tune.draw_states(cfg, cfg.base.params, jax.random.PRNGKey(0), 2)
    theta = {k: jnp.log(getattr(cfg.base.params.gains, k)) for k in cfg.tune}
    (value, _), grad = tune.make_grad(cfg)(theta, states)
    (value_c, _), fd = tune.make_central(cfg)(theta, states)
    assert float(value) == pytest.approx(float(value_c), rel=1e-12)
    assert set(fd) == set(grad) == set(cfg.tune)
    for k in cfg.tune:
        g = float(grad[k])
        assert g != 0.0 and np.isfinite(g), k
        assert abs(g - float(fd[k])) <= 1e-6 * abs(g), (k, g, float(fd[k]))


@pytest.mark.parametrize("gradient", ["central", "reverse"])
def test_the_tuner_steps_along_its_gradient(tmp_path, gradient):
    """``optimizer.gradient``: the tuner's first step is Adam's along the
    central differences at ± smoothing of the training loss (``"central"``,
    by hand here from the forward program) or along reverse mode's gradient
    (``"reverse"``), on that step's scenarios: Adam's first moment after it is
    ``0.1 ĝ`` (ĝ the gradient clipped to global norm 1), its step
    ``θ − lr ĝ/(|ĝ| + 1e-8)``; its recorded loss is the loss at the starting gains."""
    opt = {"steps": 1, "batch": 2, "gradient": gradient, "smoothing": 0.2, "learning_rate": 0.01}
    cfg = gentle_cfg(optimizer=opt, validation={"every": 0})
    res = tune.tune(cfg, tmp_path, log=lambda s: None)
    theta = {k: jnp.log(getattr(cfg.base.params.gains, k)) for k in cfg.tune}
    states = tune.draw_states(cfg, cfg.base.params, jax.random.fold_in(jax.random.PRNGKey(0), 0), 2)
    forward = tune.make_forward(cfg)
    (step,) = res["history"]
    assert step["loss"] == pytest.approx(float(forward(theta, states)[0]), rel=1e-12)
    if gradient == "central":
        g = {}
        for k in cfg.tune:
            up, down = (float(forward({**theta, k: theta[k] + d}, states)[0]) for d in (0.2, -0.2))
            g[k] = (up - down) / 0.4
    else:
        g = {k: float(v) for k, v in tune.make_grad(cfg)(theta, states)[1].items()}
    assert all(x != 0.0 for x in g.values())
    clip = min(1.0, 1.0 / np.sqrt(sum(x * x for x in g.values())))  # optimizer.clip = 1 on the global norm
    z = np.load(tmp_path / "tuner_state.npz")
    paths = jax.tree_util.tree_flatten_with_path(tune._optimizer(cfg).init(theta))[0]
    for k in cfg.tune:
        (i,) = [i for i, (path, _) in enumerate(paths)
                if any(getattr(e, "name", None) == "mu" for e in path) and any(getattr(e, "key", None) == k for e in path)]
        assert float(z[f"opt_{i}"]) == pytest.approx(0.1 * g[k] * clip, rel=1e-9), k
        want = float(theta[k]) - 0.01 * g[k] * clip / (abs(g[k] * clip) + 1e-8)
        assert np.log(step["gains"][k]) == pytest.approx(want, abs=1e-12), k


def test_central_differences_against_closed_forms():
    """``tune.central_differences`` on L = Σ c_k (θ_k − a_k)² + b θ_x³ (distinct
    c, a, b): the central difference ``2 c (θ − a) + 3 b θ² + b σ²`` where
    both sides are finite; where one side is not, the one-sided difference
    from the other (``2 c (θ − a) ∓ c σ`` for a quadratic); NaN where
    neither is; the loss and terms are those at θ."""
    c, a = {"x": 1.5, "y": 0.7, "z": 2.3, "w": 0.9}, {"x": -0.4, "y": 0.25, "z": 1.1, "w": -0.6}
    b, sigma = 0.35, 0.1

    def f(th):
        x, y, z, w = (float(th[k]) for k in "xyzw")
        bad = y < 0.0 or not 0.85 < z < 0.95 or w > 0.55  # y's lower probe, both of z's, w's upper one are outside
        loss = sum(c[k] * (float(th[k]) - a[k]) ** 2 for k in "xyzw") + b * x**3
        return (float("nan") if bad else loss), {"x": x}

    theta = {"x": jnp.asarray(0.3), "y": jnp.asarray(0.05), "z": jnp.asarray(0.9), "w": jnp.asarray(0.5)}
    (value, terms), g = tune.central_differences(f, theta, sigma)
    assert value == pytest.approx(f(theta)[0], rel=1e-15) and terms == {"x": 0.3}
    assert float(g["x"]) == pytest.approx(2 * c["x"] * (0.3 - a["x"]) + 3 * b * 0.09 + b * sigma**2, rel=1e-12)
    assert float(g["y"]) == pytest.approx(2 * c["y"] * (0.05 - a["y"]) + c["y"] * sigma, rel=1e-12)  # (L(θ + σ) − L(θ)) / σ
    assert float(g["w"]) == pytest.approx(2 * c["w"] * (0.5 - a["w"]) - c["w"] * sigma, rel=1e-12)  # (L(θ) − L(θ − σ)) / σ
    assert np.isnan(float(g["z"]))
    theta["y"] = jnp.asarray(0.15)  # both of y's probes finite: the central difference again
    assert float(tune.central_differences(f, theta, sigma)[1]["y"]) == pytest.approx(2 * c["y"] * (0.15 - a["y"]), rel=1e-12)


def test_central_differences_probe_on_the_same_scenarios_and_keys(monkeypatch):
    """``make_central``: every one of its ``2 len(tune) + 1`` forward calls
    gets the step's scenarios and, for a sampled scenario, the same keys
    (so both sides of a difference see the same noise and losses)."""
    calls = []

    def forward(th, states, *keys):
        calls.append((states, keys))
        return jnp.asarray(sum(float(v) ** 2 for v in th.values())), {}

    monkeypatch.setattr(tune, "make_forward", lambda cfg: forward)
    cfg = gentle_cfg(optimizer={"steps": 1, "batch": 2, "gradient": "central", "smoothing": 0.1})
    theta = {k: jnp.asarray(0.1 * i) for i, k in enumerate(cfg.tune)}
    for keys in (None, "KEYS"):
        calls.clear()
        _, g = tune.make_central(cfg)(theta, "STATES", keys)
        assert len(calls) == 2 * len(cfg.tune) + 1
        assert all(c == ("STATES", () if keys is None else ("KEYS",)) for c in calls)
        assert [float(g[k]) for k in cfg.tune] == pytest.approx([0.2 * i for i in range(len(cfg.tune))], abs=1e-12)


def test_an_equal_configuration_gets_the_same_program():
    """``make_grad``/``make_forward`` of equal configurations (the optimiser's
    settings are not in the loss) return the same jitted function, so it is
    traced and compiled once; any change to what the loss is built from (a
    gain of the base scenario, an objective weight, the horizon, the
    integrator) gives another."""
    a = gentle_cfg()
    assert tune.make_grad(a) is tune.make_grad(gentle_cfg(optimizer={"steps": 3, "batch": 2}))
    assert tune.make_forward(a) is tune.make_forward(gentle_cfg()) and tune.make_forward(a) is not tune.make_grad(a)
    others = [gentle_cfg(path=DATA / "gentle_sim3.toml"),
              dataclasses.replace(a, base=dataclasses.replace(a.base, params=a.base.params.replace(
                  gains=a.base.params.gains.replace(k4=a.base.params.gains.k4 * (1 + 1e-15))))),
              dataclasses.replace(a, objective={**a.objective, "itse": 0.5}),
              dataclasses.replace(a, horizon=0.2),
              dataclasses.replace(a, integrator=dataclasses.replace(a.integrator, dt=5e-4))]
    grads = [tune.make_grad(c) for c in others] + [tune.make_grad(a)]
    assert len({id(g) for g in grads}) == len(grads)


def test_tune_end_to_end_and_its_tuned_toml_from_another_directory(tmp_path, monkeypatch, capsys):
    """examples/tune.py (``mrmjax tune``'s steps on examples/tune.toml, whose base
    scenario is a path relative to it) on a tiny size: it writes
    evaluation.json, the figures, index.html and a tuned.toml that ``mrmjax
    simulate`` loads from another working directory, with the tuned gains.
    This is also tests/test_examples.py's run of that example."""
    # The configuration of test_gradient_matches_finite_differences_per_gain[sim2]
    # (its gradient program, loaded from the compilation cache), a short held-out evaluation.
    monkeypatch.chdir(tmp_path)
    # Validation on 2 scenarios by the training objective: the finite-difference test's forward program.
    monkeypatch.setattr(sys, "argv", ["tune.py", "--steps", "2", "--batch", "2", "--horizon", "0.3", "--eval-n", "2",
                                      "--eval-horizon", "0.1", "--val-n", "2", "--out", "runs/t"])
    runpy.run_path(str(REPO / "examples" / "tune.py"), run_name="__main__")
    out = tmp_path / "runs" / "t"
    ev = json.loads((out / "evaluation.json").read_text())
    for who in ("paper", "tuned"):
        assert ev[who]["n"] == 2 and ev[who]["nonfinite_fraction"] == 0.0 and ev[who]["ise_mean"] > 0
    assert ev["paper_gains"] == {"k1": 2.0, "k2": 8.0, "k3": 5.0, "k4": 5.0, "alpha": 20.0, "gamma1": 3.0, "gamma2": 0.05}
    assert ev["tuned_gains"] != ev["paper_gains"] or ev["validation"]["kept_after_steps"] == 0
    val = ev["validation"]  # after 0 (the paper's gains), 1 and 2 steps; the tuned gains are the kept entry's
    assert [e["after_steps"] for e in val["history"]] == [0, 1, 2] and val["n"] == 2 and val["seed"] != 12345
    assert val["history"][0]["gains"] == pytest.approx(ev["paper_gains"], rel=1e-14)
    assert val["kept_after_steps"] == tune.best_validation(val["history"])["after_steps"]
    assert ev["tuned_gains"] == pytest.approx(val["history"][val["kept_after_steps"]]["gains"], rel=1e-14)
    assert val["program"] == "training" and val["history"][0]["loss"] > val["history"][0]["ise_mean"] > 0
    assert ev["timing"]["cpu_s"] > 0 and ev["peak_torque_ratio"] == ev["tuned"]["peak_torque_max"] / ev["paper"]["peak_torque_max"]
    assert all((out / f).stat().st_size > 0 for f in ev["figures"])
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    # 0.05 s, as conftest.py's tiny_run (tests/test_cli.py's format test): the same program.
    assert mrmjax.cli.main(["simulate", str(out / "tuned.toml"), "--out", "sim", "--horizon", "0.05", "--no-figures"]) == 0
    from mrmjax import load_scenario

    sc = load_scenario(str(out / "tuned.toml"))
    for k, v in ev["tuned_gains"].items():
        assert float(getattr(sc.params.gains, k)) == v
    np.testing.assert_allclose(sc.state0.q[1], [0.0108, 1.0363])  # the base scenario's gentle start
    assert json.loads((tmp_path / "elsewhere" / "sim" / "metrics.json").read_text())
    page = (out / "index.html").read_text()  # the folder's page: gains, held-out metrics, figures, configuration
    assert f"<td>k4</td><td class=\"num\">5</td><td class=\"num\">{ev['tuned_gains']['k4']:.4g}</td>" in page
    assert page.count("data:image/png;base64,") == 2 and "0 of 2 training steps non-finite" in page
    assert f"kept the gains after {val['kept_after_steps']} steps" in page
    assert f'scenario = "{REPO / "examples" / "gentle_sim2.toml"}"' in page and "<script" not in page
    _browser.check_page(out / "index.html", 2)  # last: skips without a browser


def test_lemma3_penalty():
    p = mrmjax.load_scenario("sim2").params
    c12 = tune.observer_bound_sum(p.leader, p.gains.k1, 20.0)
    assert float(c12) == pytest.approx(np.sqrt(10), rel=1e-6)  # c1 = c2 = 0.5 √10 at k1 = 2
    assert sum(mrmjax.observer_bounds(p.leader, 5.0, 20.0)) == pytest.approx(float(tune.observer_bound_sum(p.leader, 5.0, 20.0)), rel=1e-6)
    g = p.gains
    assert float(tune.lemma3_violation(g, 0.382, c12)) == 0.0
    assert float(tune.lemma3_violation(g.replace(k3=jnp.asarray(3.0)), 0.382, c12)) == pytest.approx((np.sqrt(10) - 3) ** 2, rel=1e-5)
    assert float(tune.lemma3_violation(g.replace(k1=jnp.asarray(13.0)), 0.382, c12)) == pytest.approx((13 - 4 * 8 * 0.382) ** 2)


@pytest.fixture(scope="module")
def tiny_grad():
    """One compiled gradient for the tuner-logic tests below: that of
    test_gradient_matches_finite_differences_per_gain[sim2] (the optimiser's
    settings are not in it; loaded from the compilation cache)."""
    return tune.make_grad(gentle_cfg(optimizer={"steps": 3, "batch": 2}))


def _fake_validate(scores, peaks=None):
    """A validation in pure Python: the n-th call's ISE is ``scores[n]``, its
    peak torque ``peaks[n]`` (1 without ``peaks``)."""
    calls = []

    def validate(theta):
        calls.append(theta)
        n = len(calls) - 1
        return {"ise_mean": scores[n], "ise_max": 1.0, "peak_torque_max": 1.0 if peaks is None else peaks[n],
                "nonfinite_fraction": 0.0, "settled_fraction": 0.0}

    return validate


def test_resume_matches_uninterrupted(tmp_path, tiny_grad):
    """A run stopped after 2 of 3 steps and resumed from its checkpoint ends
    bit-identical to the uninterrupted one: the last and the best gains,
    and the validation entries (validation here is pure Python)."""
    cfg3 = gentle_cfg(optimizer={"steps": 3, "batch": 2})
    full = tune.tune(cfg3, tmp_path / "full", log=lambda s: None, grad_fn=tiny_grad,
                     validate_fn=_fake_validate([4.0, 3.0, 5.0, 6.0]))
    cfg2 = gentle_cfg(optimizer={"steps": 2, "batch": 2})
    tune.tune(cfg2, tmp_path / "part", log=lambda s: None, grad_fn=tiny_grad, validate_fn=_fake_validate([4.0, 3.0, 5.0]))
    resumed = tune.tune(cfg3, tmp_path / "part", resume=True, log=lambda s: None, grad_fn=tiny_grad,
                        validate_fn=_fake_validate([6.0]))
    assert len(resumed["history"]) == 3 and all(h["finite"] for h in resumed["history"])
    assert resumed["validation"] == full["validation"] and [e["after_steps"] for e in full["validation"]] == [0, 1, 2, 3]
    for k in cfg3.tune:
        assert float(resumed["theta"][k]) == float(full["theta"][k])
        assert float(resumed["last_theta"][k]) == float(full["last_theta"][k])
    base = {k: float(getattr(cfg3.base.params.gains, k)) for k in cfg3.tune}
    assert any(resumed["history"][-1]["gains"][k] != base[k] for k in cfg3.tune)


def test_back_off_on_non_finite(tmp_path, tiny_grad):
    """A non-finite loss (here every mini-batch's state is NaN, through the
    real rollout) at every step: the tuner halves its learning rate each time,
    starting from the configured one, and never moves a gain."""
    cfg = gentle_cfg(optimizer={"steps": 3, "batch": 2, "learning_rate": 0.07}, validation={"every": 0})
    poisoned = lambda theta, states: tiny_grad(theta, states.replace(qd=states.qd * jnp.nan))
    res = tune.tune(cfg, tmp_path, log=lambda s: None, grad_fn=poisoned)
    h = res["history"]
    assert len(h) == 3 and not any(x["finite"] for x in h)
    # Each record holds the rate after its step: halved from the configured 0.07 at the first.
    assert [x["learning_rate"] for x in h] == pytest.approx([0.035, 0.0175, 0.00875], rel=1e-12)
    base = {k: float(getattr(cfg.base.params.gains, k)) for k in cfg.tune}
    for x in h:
        assert x["gains"] == pytest.approx(base)
    for k in cfg.tune:
        assert float(jnp.exp(res["theta"][k])) == pytest.approx(base[k], rel=1e-14)


def test_tuner_keeps_the_best_on_validation_and_follows_its_schedule(tmp_path, tiny_grad):
    """Validation every 2 of 5 steps (after 0, 2, 4 and the last, 5): the
    lowest ISE is after 2 steps, not the last; the entry after 4 has a lower
    ISE still but a peak torque above the starting gains', so it is passed
    over. The gains returned are those validated after 2 steps. The learning
    rate of each step is the cosine schedule's with a warmup."""
    opt = {"steps": 5, "batch": 2, "learning_rate": 0.05, "schedule": "cosine", "warmup": 1, "final_fraction": 0.2}
    cfg = gentle_cfg(optimizer=opt, validation={"every": 2})
    res = tune.tune(cfg, tmp_path, log=lambda s: None, grad_fn=tiny_grad,
                    validate_fn=_fake_validate([4.0, 3.0, 1.0, 5.0], peaks=[10.0, 10.0, 11.0, 9.0]))
    val = res["validation"]
    assert [e["after_steps"] for e in val] == [0, 2, 4, 5]
    assert res["best"] is val[1]
    for k in cfg.tune:
        assert float(res["theta"][k]) == val[1]["theta"][k] == pytest.approx(np.log(res["history"][1]["gains"][k]), rel=1e-12)
        assert float(res["last_theta"][k]) == val[3]["theta"][k]
    assert res["theta"]["k4"] != res["last_theta"]["k4"]
    assert [h["learning_rate"] for h in res["history"]] == pytest.approx([tune.learning_rate_at(opt, s) for s in range(5)])
    assert [h["learning_rate"] for h in res["history"]][:2] == pytest.approx([0.025, 0.05])


def test_best_validation_rule():
    """Lowest ISE mean among entries with every run finite and a peak torque
    no higher than the first (starting) entry's; the first when none is."""
    e = lambda n, ise, peak, bad=0.0: {"after_steps": n, "ise_mean": ise, "peak_torque_max": peak, "nonfinite_fraction": bad}
    start = e(0, 1.0, 10.0)
    assert tune.best_validation([start, e(1, 0.5, 10.0), e(2, 0.7, 9.0)])["after_steps"] == 1  # not the last
    assert tune.best_validation([start, e(1, 0.5, 10.5), e(2, 0.7, 9.0)])["after_steps"] == 2  # over the peak
    assert tune.best_validation([start, e(1, 0.1, 5.0, bad=0.125), e(2, 0.9, 9.0)])["after_steps"] == 2  # a run non-finite
    assert tune.best_validation([start, e(1, 2.0, 9.0), e(2, 0.9, 11.0)])["after_steps"] == 0  # none better
    assert tune.best_validation([start, e(1, 0.5, 9.0), e(2, 0.5, 8.0)])["after_steps"] == 1  # tie: the earliest


def test_learning_rate_schedules():
    """``learning_rate_at`` against optax's warmup-cosine schedule, and the
    geometric decay between the same end points."""
    import optax

    o = {"learning_rate": 0.2, "steps": 10, "warmup": 2, "final_fraction": 0.1, "schedule": "cosine"}
    ref = optax.warmup_cosine_decay_schedule(0.2 / 3, 0.2, 2, 9, 0.02)
    assert [tune.learning_rate_at(o, s) for s in range(10)] == pytest.approx([float(ref(s)) for s in range(10)], rel=1e-6)
    o["schedule"] = "exponential"
    assert [tune.learning_rate_at(o, s) for s in range(2, 10)] == pytest.approx(0.2 * 0.1 ** (np.arange(8) / 7), rel=1e-12)
    o["schedule"] = "constant"
    assert [tune.learning_rate_at(o, s) for s in range(10)] == pytest.approx([0.2 / 3, 0.4 / 3] + [0.2] * 8)


def test_two_checkpoint_schedules_plan_and_run_alike():
    """The tuner's configuration under its default memory budget (every step
    rematerialised, nothing else) and under a budget nothing fits (the least
    memory: blocks of intervals, each interval, each step): the plans, and
    the same loss from the two programs' differently nested scans. Their
    gradients are checked against central differences where each schedule is
    used: the default budget's by test_gradient_matches_finite_differences_per_gain,
    the three levels' by tests/test_rollout.py::test_grad_every_gain_c29 and
    tests/test_switches.py::test_gradient_through_located_switches (both
    through the same plan-driven code, ``_rollout._fixed_steps``)."""
    cfg = gentle_cfg(optimizer={"steps": 3, "batch": 2})
    tight = dataclasses.replace(cfg, integrator=dataclasses.replace(cfg.integrator, memory_budget=1e-6))
    states = tune.draw_states(cfg, cfg.base.params, jax.random.PRNGKey(3), 2)
    plans = [[s["plan"] for s in mrmjax.solvers._rollout.checkpoint_schedule(c.base.params, states, c.horizon, save_every=c.save_every,
                                                                     integrator=c.integrator)["segments"]] for c in (cfg, tight)]
    assert plans == [["remat each step"], ["remat blocks of 5 intervals, each interval, each step"]]
    theta = {k: jnp.log(getattr(cfg.base.params.gains, k)) for k in cfg.tune}
    value = lambda c: float(tune.make_forward(c)(theta, states)[0])
    v1, v2 = value(cfg), value(tight)  # v1: the finite-difference test's program
    assert np.isfinite(v1) and v2 == pytest.approx(v1, rel=1e-12)


@pytest.mark.parametrize("budget", [-1.0, 0, "256", float("nan"), True, [256]])
def test_bad_memory_budget(budget):
    """RK4 rejects a memory budget that is not a positive number of MiB when it is built, before anything compiles."""
    with pytest.raises(ValueError, match=r"RK4.memory_budget = .* must be a finite number of MiB > 0"):
        mrmjax.RK4(checkpoint=True, memory_budget=budget)


def test_torque_excess_is_the_hinge_on_peak_torque():
    """``torque_excess`` = (peak / limit − 1)² above the limit, 0 below it (one
    scenario, so the batch mean is that scenario's value). Both limits in one
    program: the two losses' rollouts are the same computation, compiled once."""
    limits = (1.0, 1e12)
    cfgs = [_cfg(objective={"torque_excess": 1.0, "torque_limit": limit, "ise": 0.0, "terminal": 0.0, "itse": 0.0,
                            "effort": 0.0, "lemma3": 0.0}) for limit in limits]
    losses = [tune.make_loss(cfg, cfg.horizon, cfg.integrator, save_every=0.001) for cfg in cfgs]
    states = tune.draw_states(cfgs[0], cfgs[0].base.params, jax.random.PRNGKey(0), 1)
    theta = {k: jnp.log(getattr(cfgs[0].base.params.gains, k)) for k in cfgs[0].tune}
    for limit, (total, terms) in zip(limits, jax.jit(lambda th, s: [f(th, s) for f in losses])(theta, states)):
        peak = float(terms["peak_torque"])
        assert peak > 1.0
        assert float(total) == pytest.approx(max(peak / limit - 1.0, 0.0) ** 2, rel=1e-12)
        assert float(total) == float(terms["torque_excess"])
        assert float(terms["late_ise"]) == float(terms["ise"]) > 0  # late_start = 0: the window is the whole horizon


def test_late_ise_is_the_ise_of_the_late_window():
    """``late_ise`` (:func:`tune.late_window_ise`): the trapezoid of the squared
    error over ``[late_start, end]`` only, against numpy's over the samples
    picked by their times; ``late_start`` = 0 is the whole ISE. (Its wiring into
    the loss: :func:`test_torque_excess_is_the_hinge_on_peak_torque`.)"""
    rng = np.random.default_rng(3)
    e2 = rng.uniform(0.1, 1.0, (2, 41))
    ts = np.arange(41) * 0.05
    for start in (0.0, 0.05, 1.2, 1.95):
        late = ts >= start - 1e-12
        want = np.trapezoid(e2[:, late], ts[late], axis=-1)
        np.testing.assert_allclose(np.asarray(tune.late_window_ise(jnp.asarray(e2), 0.05, start)), want, rtol=1e-13)
    assert float(tune.late_window_ise(jnp.asarray(e2), 0.05, 1.95)[0]) == pytest.approx(0.025 * (e2[0, -2] + e2[0, -1]))


@pytest.mark.parametrize("raw, match", [
    ({"scenario": "sim2", "tune": ["k4"], "colour": 1}, "unknown key 'colour'"),
    ({"scenario": "sim2", "tune": ["kp"]}, "'kp' is not a gain"),
    ({"scenario": "sim2", "tune": []}, "'tune' is missing or empty"),
    ({"tune": ["k4"]}, "'scenario' is missing"),
    ({"scenario": "sim2", "tune": ["k4"], "optimizer": {"learning_rate": -1.0}}, "must be ≥ 0"),
    ({"scenario": "sim1a", "tune": ["k1"]}, "needs a controller"),
    ({"scenario": "sim2", "tune": ["k4"], "sign_eps": 0.0}, "sign_eps must be > 0"),
    ({"scenario": "sim2", "tune": ["k4"], "objective": {"torque_excess": 1.0}}, "needs objective.torque_limit"),
    ({"scenario": "sim2", "tune": ["k4"], "integrator": {"memory_budget": -64.0}}, "memory_budget = -64.0 must be > 0"),
    ({"scenario": "sim2", "tune": ["k4"], "integrator": {"memory_budget": 0}}, "memory_budget = 0 must be > 0"),
    ({"scenario": "sim2", "tune": ["k4"], "integrator": {"memory_budget": "lots"}}, "memory_budget' must be a number"),
    ({"scenario": "sim2", "tune": ["k4"], "optimizer": {"schedule": "step"}}, "'step' is not a schedule; choose from constant"),
    ({"scenario": "sim2", "tune": ["k4"], "optimizer": {"schedule": 1}}, "'optimizer.schedule' must be a string"),
    ({"scenario": "sim2", "tune": ["k4"], "optimizer": {"warmup": 20}}, r"warmup = 20 must be < optimizer.steps = 20"),
    ({"scenario": "sim2", "tune": ["k4"], "optimizer": {"final_fraction": 0.0}}, r"final_fraction = 0.0 must be in \(0, 1\]"),
    ({"scenario": "sim2", "tune": ["k4"], "optimizer": {"final_fraction": 1.5}}, r"final_fraction = 1.5 must be in \(0, 1\]"),
    ({"scenario": "sim2", "tune": ["k4"], "optimizer": {"gradient": "forward"}}, r"gradient = 'forward': choose from reverse, central"),
    ({"scenario": "sim2", "tune": ["k4"], "optimizer": {"smoothing": 0.0}}, r"smoothing = 0.0 must be in \(0, 1\]"),
    ({"scenario": "sim2", "tune": ["k4"], "optimizer": {"smoothing": 2.0}}, r"smoothing = 2.0 must be in \(0, 1\]"),
    ({"scenario": "sim2", "tune": ["k4"], "optimizer": {"learning_rate": 0}}, "learning_rate must be > 0"),
    ({"scenario": "sim2", "tune": ["k4"], "objective": {"late_ise": 1.0}}, r"late_ise needs 0 < objective.late_start"),
    ({"scenario": "sim2", "tune": ["k4"], "objective": {"late_ise": 1.0, "late_start": 3.0}},
     r"late_start ≤ horizon − save_every = 2.99 s \(late_start = 3\)"),
    ({"scenario": "sim2", "tune": ["k4"], "objective": {"late_ise": 1.0, "late_start": 0.015}},
     "late_start = 0.015 s must be a multiple of save_every = 0.01 s"),
    ({"scenario": "sim2", "tune": ["k4"], "objective": {"late_start": 1.0}}, "late_start is set but objective.late_ise = 0"),
    ({"scenario": "sim2", "tune": ["k4"], "validation": {"decay": 1}}, "unknown key 'validation.decay'"),
    ({"scenario": "sim2", "tune": ["k4"], "validation": {"n": 0}}, "validation.n must be ≥ 1"),
    ({"scenario": "sim2", "tune": ["k4"], "validation": {"every": 1.5}}, "'validation.every' must be an integer"),
    ({"scenario": "sim2", "tune": ["k4"], "validation": {"program": "evaluation", "horizon": 0}}, "validation.horizon = 0 must be > 0"),
    ({"scenario": "sim2", "tune": ["k4"], "validation": {"horizon": 5.0}}, "validation.horizon is for program = \"evaluation\" only"),
    ({"scenario": "sim2", "tune": ["k4"], "validation": {"program": "exact"}}, "validation.program = 'exact': choose from training"),
    ({"scenario": "sim2", "tune": ["k4"], "validation": {"seed": 7}, "evaluation": {"seed": 7}}, "must not be the held-out set"),
])
def test_bad_tune_files(raw, match):
    with pytest.raises(tune.TuneError, match=match):
        tune.load_config(raw)


def test_lemma3_penalty_refused_on_a_directed_graph(tmp_path):
    """Lemma 3's penalty uses λmin(H) of an undirected graph: on a directed one
    the tuner says so (without the penalty it loads)."""
    f = tmp_path / "directed.toml"
    f.write_text('extends = "sim2"\n[graph]\ndirected = true\nedges = [[2, 1], [3, 2], [4, 3], [1, 4]]\n'
                 'leader_access = [1]\n')
    raw = {"scenario": str(f), "tune": ["k4"], "objective": {"lemma3": 1.0}}
    with pytest.raises(tune.TuneError, match="graph is directed: set objective.lemma3 = 0"):
        tune.load_config(raw)
    assert tune.load_config({**raw, "objective": {"lemma3": 0.0}}).tune == ("k4",)


def test_example_file_loads():
    cfg = tune.load_config("experiments/tune/small.toml")
    assert cfg.tune == ("k1", "k2", "k3", "alpha", "gamma1") and cfg.integrator.checkpoint
    assert cfg.optimizer["schedule"] == "cosine" and cfg.validation["program"] == "training"
    c43 = tune.load_config("experiments/tune/small_c43.toml")
    assert c43.base.params.controller == "c43" and c43.tune == ("k1", "k2", "k3", "alpha")
    stage1 = tune.load_config("experiments/tune/settle_c29_stage1.toml")  # warm-started from small.toml's tuned gains
    assert stage1.tune == ("gamma2", "alpha") and float(stage1.base.params.gains.alpha) == pytest.approx(164.561, rel=1e-5)
    assert stage1.objective["late_ise"] > 0 and stage1.objective["late_start"] == 5.0
    settle = tune.load_config("experiments/tune/settle_c29.toml")  # stage 2, from stage 1's tuned gains
    g = settle.base.params.gains
    assert settle.tune == ("gamma2", "k4") and float(g.alpha) == pytest.approx(365.561, rel=1e-5)
    assert float(g.gamma2) == pytest.approx(0.266147, rel=1e-5) and float(g.k1) == pytest.approx(42.904, rel=1e-4)


def test_a_sampled_scenario_is_tuned_as_it_runs():
    """Around examples/gentle_1khz.toml (1 kHz, noisy sensors, delay, loss):
    the loss's ISE and effort are those of each member's own sampled rollout
    (``mrmjax.rollout`` under that member's key, the torque it holds, records
    summed here by the trapezoid rule), averaged; two members from one initial
    state differ through their keys alone. The training horizon must lie on the
    sample grid, said before compiling."""
    with pytest.raises(tune.TuneError, match=r"horizon = 0.0215 with the scenario's implementation.control_period"):
        _cfg(str(REPO / "examples" / "gentle_1khz.toml"), horizon=0.0215)
    cfg = _cfg(str(REPO / "examples" / "gentle_1khz.toml"), horizon=0.02, save_every=0.01)
    p = cfg.base.params
    one = tune.draw_states(cfg, p, jax.random.PRNGKey(4), 1)
    states = jax.tree.map(lambda a: jnp.concatenate([a, a]), one)
    keys = tune.draw_keys(cfg, jax.random.PRNGKey(4), 2)
    assert keys.shape == (2, 2) and not np.array_equal(keys[0], keys[1])
    theta = {k: jnp.log(getattr(p.gains, k)) for k in cfg.tune}
    loss = jax.jit(tune.make_loss(cfg, cfg.horizon, cfg.integrator, cfg.save_every))
    _, terms = loss(theta, states, keys)
    _, same = loss(theta, states, jnp.stack([keys[0], keys[0]]))
    # mrmjax.simulate as `mrmjax simulate` calls it: test_sampled.py's run of the example is this program.
    direct = lambda k, s: mrmjax.simulate(p.replace(sampling=p.sampling.replace(key=k)), s, 0.02, save_every=0.01,
                                          integrator=cfg.base.integrator).ys
    ise, effort = [], []
    for i in range(2):
        rec = direct(keys[i], jax.tree.map(lambda a: a[0], one))
        e2 = np.mean(np.sum((np.asarray(rec["X"]) - np.asarray(rec["X0"])[:, None]) ** 2, -1), -1)
        tau2 = np.mean(np.sum(np.asarray(rec["tau"]) ** 2, -1), -1)
        ise.append(np.sum(e2[1:] + e2[:-1]) * 0.005)
        effort.append(np.sum(tau2[1:] + tau2[:-1]) * 0.005)
    assert abs(effort[0] - effort[1]) > 1e-6 * effort[0]  # the keys' noise moves the torque
    np.testing.assert_allclose([float(terms["ise"]), float(terms["effort"])], [np.mean(ise), np.mean(effort)],
                               rtol=1e-12)
    np.testing.assert_allclose(float(same["effort"]), effort[0], rtol=1e-12)
