"""RK4 that locates the observer's sign switches (``RK4(locate_switches=True)``):
the step on a system with a closed-form solution, the rollout plumbing on
both vector-field paths, and the accuracy it buys on Simulation 2."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax.laws import _c29_planar as closed_form
from mrmjax.solvers._integrate import _first_crossing, rk4_step, switched_rk4_step


def test_first_crossing():
    h = 1.0
    # σ(s) = 0.5 - s: one zero at 0.5.
    r, c = _first_crossing(jnp.array(0.5), jnp.array(-1.0), jnp.array(0.0), h)
    assert bool(c) and float(r) == pytest.approx(0.5, abs=1e-12)
    # σ(s) = 1 - s²/2 on [0, 1]: no zero inside the step.
    r, c = _first_crossing(jnp.array(1.0), jnp.array(0.0), jnp.array(-1.0), h)
    assert not bool(c) and float(r) == h
    # σ(s) = 0.02 - 0.4 s + s² (s2 = 2): dips across zero and back inside the step; first zero at 0.0528.
    r, c = _first_crossing(jnp.array(0.02), jnp.array(-0.4), jnp.array(2.0), h)
    assert bool(c) and float(r) == pytest.approx(0.2 - np.sqrt(0.02), abs=1e-9)
    # Elementwise, with a per-member step.
    r, c = _first_crossing(jnp.array([0.5, -0.5]), jnp.array([-1.0, -1.0]), jnp.zeros(2), jnp.array([1.0, 2.0]))
    np.testing.assert_array_equal(np.asarray(c), [True, False])
    np.testing.assert_allclose(np.asarray(r), [0.5, 2.0])


def _bang_bang(x0, t):
    """x'' = -sgn(x) from (x0 > 0, v = 0): parabolic arcs, a zero crossing
    every 2 √(2 x0) after the first at √(2 x0); the exact (x, v) at t."""
    quarter = np.sqrt(2 * x0)
    tau = t % (4 * quarter)
    if tau < quarter:
        return x0 - tau**2 / 2, -tau
    if tau < 3 * quarter:
        s = tau - 2 * quarter  # symmetric arc through x = -x0 at tau = 2 quarter
        return -x0 + s**2 / 2, s
    s = tau - 4 * quarter
    return x0 - s**2 / 2, -s


def test_switched_step_is_exact_on_piecewise_quadratics():
    """x'' = -sgn(x): every arc is a quadratic, which RK4 integrates exactly,
    and so does the switch location (a quadratic's zero): the located RK4 is
    exact to round-off through many crossings, where plain RK4 is not."""
    def f(y, t, signs=None):
        s = jnp.sign(y[0]) if signs is None else jnp.where(jnp.isnan(signs), jnp.sign(y[0]), signs)
        return jnp.stack([y[1], -s]), None

    switching = lambda y, dy, t: (y[0], y[1], dy[1])
    one = lambda r: r
    h, n = 0.1, 200  # crossings every 2.83 s from t = 1.41 s: seven of them, none on the grid
    x0 = 1.0

    def run(step):
        def body(y, k):
            return step(y, k * h), None
        return jax.lax.scan(body, jnp.array([x0, 0.0]), jnp.arange(n, dtype=jnp.float64))[0]

    located = run(lambda y, t: switched_rk4_step(f, switching, one, y, t, jnp.asarray(h))[0])
    plain = run(lambda y, t: rk4_step(lambda y_, t_: f(y_, t_), y, t, h)[0])
    exact = np.array(_bang_bang(x0, n * h))
    np.testing.assert_allclose(np.asarray(located), exact, atol=1e-11)
    assert np.max(np.abs(np.asarray(plain) - exact)) > 1e-4


def test_switched_step_from_a_zero_of_the_switching_function():
    """x'' = -sgn(x) from x = 0, v = 1: the step starts on the switching
    surface (held sign: the one it moves towards), and every later crossing
    falls on the step grid (t = 2, 4, ...), within round-off of a step end."""
    def f(y, t, signs=None):
        s = jnp.sign(y[0]) if signs is None else jnp.where(jnp.isnan(signs), jnp.sign(y[0]), signs)
        return jnp.stack([y[1], -s]), None

    switching = lambda y, dy, t: (y[0], y[1], dy[1])
    h, n = 0.1, 100  # t = 10: two and a half periods of 4 s, x = 0 and v = -1 again

    def body(y, k):
        return switched_rk4_step(f, switching, lambda r: r, y, k * h, jnp.asarray(h))[0], None

    y = jax.lax.scan(body, jnp.array([0.0, 1.0]), jnp.arange(n, dtype=jnp.float64))[0]
    np.testing.assert_allclose(np.asarray(y), [0.0, -1.0], atol=1e-9)


def test_switched_step_without_a_switch_is_rk4(sim2):
    """Far from any switch (σ keeps its sign over the step) the located step
    is plain RK4, bit for bit up to the fusion barrier."""
    p, s = sim2.params, sim2.state0
    f = lambda y, t, signs=None: closed_form.c29_rates(p, y, t, signs=signs)
    sw = lambda y, dy, t: closed_form.c29_switching(p, y, dy, t)
    one = lambda tree: jnp.min(jnp.stack([jnp.min(a) for a in jax.tree.leaves(tree)]))
    y = closed_form.unpack(s)
    h = 1e-6
    (sig, _, _) = sw(y, f(y, 0.0)[0], 0.0)
    assert min(float(jnp.min(jnp.abs(a))) for a in sig) > 1e-3  # no switch within 1e-6 s
    a, _ = jax.jit(lambda y: switched_rk4_step(f, sw, one, y, 0.0, h))(y)
    b, _ = jax.jit(lambda y: rk4_step(lambda y_, t_: f(y_, t_), y, 0.0, h))(y)
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-14, atol=1e-15, err_msg=str(k))


@pytest.fixture(scope="module")
def warm():
    """Simulation 2 at t = 1 s (through its stiff start), the leader phase-shifted
    so a rollout from t = 0 continues it; and two perturbed copies."""
    sc = mrmjax.load_scenario("sim2")
    integ = mrmjax.RK4(dt=2.5e-5)
    sol = mrmjax.simulate(sc.params, sc.state0, 1.0, save_every=0.5, integrator=integ, save=lambda p, s, t: s.q)
    assert not bool(sol.health.nonfinite)
    lead = sc.params.leader
    params = sc.params.replace(leader=dataclasses.replace(lead, phase=lead.phase + lead.omega * 1.0))
    rng = np.random.default_rng(0)
    s = sol.final
    states = jax.tree.map(lambda a: jnp.stack([a, a, a]), s)
    states = states.replace(q=states.q.at[1:].add(0.01 * rng.standard_normal((2,) + s.q.shape)),
                            vhat=states.vhat.at[1:].add(0.01 * rng.standard_normal((2,) + s.vhat.shape)))
    return params, states


def _x(p, s, t):
    return mrmjax.measure(p, s)[0]


def _batch_program(dt, locate, horizon):
    integ = mrmjax.RK4(dt=dt, locate_switches=locate)
    return jax.jit(lambda p, s: mrmjax.rollout_batch(p, s, horizon, save_every=0.05, integrator=integ, save=_x))


_programs = functools.cache(_batch_program)


#: The located step of the 1-2 s window test: the batch, vmap and per-member
#: tests below run the window's programs (same step, horizon, save grid).
WINDOW_DT = 2.5e-3


def _batch(params, states, dt, locate, horizon=1.0, fresh=False):
    """The batch rollout from ``(params, states)``; one jitted program per
    setting, shared by the tests; ``fresh``: a new one (traced afresh)."""
    return (_batch_program if fresh else _programs)(dt, locate, horizon)(params, states)


def test_located_rk4_on_simulation_2_window(warm):
    """Simulation 2 from t = 1 s to 2 s (the first half of the benchmark's
    time-to-accuracy window, 1-3 s): at a 2.5 ms step the located RK4 is
    within 1e-4 m of plain RK4 at 25 µs (itself ≈ 1e-5 m from a DOP853
    reference), and more than 10× closer than plain RK4 at the same step
    (plain RK4 needs 0.4 ms for 1e-4 m: benchmarks/quick.json)."""
    params, states = warm
    ref = np.asarray(_batch(params, states, 2.5e-5, False).ys)
    loc = _batch(params, states, WINDOW_DT, True)
    plain = np.asarray(_batch(params, states, WINDOW_DT, False).ys)
    err_loc = np.max(np.abs(np.asarray(loc.ys) - ref))
    err_plain = np.max(np.abs(plain - ref))
    assert err_loc < 1e-4, (err_loc, err_plain)
    assert err_plain > 10 * err_loc, (err_loc, err_plain)
    assert not np.any(np.asarray(loc.health.nonfinite))
    # float32 (what sweeps run): the switches located too, within float32's reach.
    as32 = lambda tree: jax.tree.map(lambda a: a.astype(jnp.float32) if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)
    loc32 = _batch(as32(params), as32(states), WINDOW_DT, True)
    assert loc32.ys.dtype == jnp.float32 and not np.any(np.asarray(loc32.health.nonfinite))
    err_32 = np.max(np.abs(np.asarray(loc32.ys, np.float64) - ref))
    assert err_32 < 2e-4 and err_plain > 5 * err_32, (err_32, err_loc, err_plain)


def test_located_rollout_batch_equals_vmap_of_rollout(warm):
    """The batch-minor path (one split time per member) against vmap(rollout)
    on the closed form. (The generic pipeline takes held signs as the closed
    form does: tests/test_closed_form.py::test_held_signs_equal_the_generic_pipeline;
    the rollout code that passes them is the same for both fields.)"""
    params, states = warm
    integ = mrmjax.RK4(dt=WINDOW_DT, locate_switches=True)
    batch = _batch(params, states, WINDOW_DT, True)  # the window test's programs
    one = lambda p, s: mrmjax.rollout(p, s, 1.0, save_every=0.05, integrator=integ, save=_x)
    vm = jax.jit(jax.vmap(one, in_axes=(None, 0)))(params, states)
    np.testing.assert_allclose(np.asarray(batch.ys), np.asarray(vm.ys), rtol=0, atol=1e-12)
    # The switches were met: the located run is not the plain one.
    plain = _batch(params, states, WINDOW_DT, False)
    assert np.max(np.abs(np.asarray(plain.ys) - np.asarray(batch.ys))) > 1e-7


def test_located_ignored_with_the_smooth_sign(warm, monkeypatch):
    """The gate: with the exact sgn the located step is taken; with the smooth
    sign (nothing to locate) the rollout takes plain RK4 steps, and its result
    is plain RK4's."""
    from mrmjax.solvers import _rollout

    params, states = warm
    calls = []
    located = _rollout.switched_rk4_step
    monkeypatch.setattr(_rollout, "switched_rk4_step", lambda *a, **k: calls.append(1) or located(*a, **k))
    _batch(params, states, WINDOW_DT, True, fresh=True)  # traced afresh, compiled as in the tests above: cached
    assert calls, "the exact sgn did not take the located step"
    calls.clear()
    p = params.replace(sign_eps=0.05)
    a = _batch(p, states, 1e-3, True, 0.2, fresh=True)
    assert not calls, "the smooth sign took the located step"
    b = _batch(p, states, 1e-3, False, 0.2, fresh=True)
    np.testing.assert_array_equal(np.asarray(a.ys), np.asarray(b.ys))


def test_scenario_key():
    sc = mrmjax.load_scenario("sim2", overrides={"integrator": {"method": "rk4", "dt": 1e-3, "locate_switches": True}})
    assert sc.integrator == mrmjax.RK4(dt=1e-3, locate_switches=True)
    # The adaptive default locates them too; a file may turn that off.
    assert mrmjax.load_scenario("sim2").integrator.locate_switches
    off = mrmjax.load_scenario("sim2", overrides={"integrator": {"locate_switches": False, "h_switch_min": 2e-4}})
    assert off.integrator == mrmjax.Adaptive(locate_switches=False, h_switch_min=2e-4)
    with pytest.raises(mrmjax.ScenarioError, match="h_switch_min"):
        mrmjax.load_scenario("sim2", overrides={"integrator": {"h_switch_min": 0.0}})
    with pytest.raises(mrmjax.ScenarioError, match="no switches to locate"):
        mrmjax.load_scenario("sim2", overrides={"integrator": {"locate_switches": True}, "observer": {"sign_eps": 0.05}})
    assert mrmjax.load_scenario("sim2", overrides={"observer": {"sign_eps": 0.05}}).integrator == mrmjax.Adaptive()
    with pytest.raises(mrmjax.ScenarioError, match="must be a boolean"):
        mrmjax.load_scenario("sim2", overrides={"integrator": {"method": "rk4", "locate_switches": 1}})
    with pytest.raises(mrmjax.ScenarioError, match="no switches to locate"):
        mrmjax.load_scenario("sim2", overrides={"integrator": {"method": "rk4", "locate_switches": True},
                                                "observer": {"sign_eps": 0.05}})


def test_located_rollout_batch_with_batched_params(warm):
    """Per-member parameters (what sweeps run): each member's leader phase and
    gains differ; each member of the batch-minor located path equals that
    member of the shared-parameter batch run with its parameters (the program
    of test_located_rollout_batch_equals_vmap_of_rollout, checked
    there against vmap(rollout))."""
    params, states = warm
    k3 = params.gains.k3 * jnp.array([1.0, 1.5, 0.7])
    phase = params.leader.phase + jnp.array([0.0, 0.3, -0.2])
    member = lambda j: params.replace(gains=params.gains.replace(k3=k3[j]),
                                      leader=dataclasses.replace(params.leader, phase=phase[j]))
    bp = jax.tree.map(lambda *a: jnp.stack(a), *[member(j) for j in range(3)])
    integ = mrmjax.RK4(dt=WINDOW_DT, locate_switches=True)
    batch = jax.jit(lambda p, s: mrmjax.rollout_batch(p, s, 1.0, save_every=0.05, integrator=integ, save=_x,
                                                      batch_params=True))(bp, states)
    for j in range(3):
        shared = _batch(member(j), states, WINDOW_DT, True)
        np.testing.assert_allclose(np.asarray(batch.ys[j]), np.asarray(shared.ys[j]), rtol=0, atol=1e-12)
    assert np.max(np.abs(np.asarray(batch.ys[1]) - np.asarray(_batch(params, states, WINDOW_DT, True).ys[1]))) > 1e-6


def test_sweep_key():
    from mrmjax.sweep import _config, _program

    base = dict(n_scenarios=4, n_agents=[4], horizon=1.0)
    plain = _config.parse_sweep(base)
    on = _config.parse_sweep({**base, "integrator": {"locate_switches": True}})
    assert _program.integrator(on).locate_switches and not _program.integrator(plain).locate_switches
    assert on.digest != plain.digest
    # The digest of this sweep at 00d62a5, before the key existed: old runs still resume.
    assert plain.digest == "60c2e0fab808bd99ea7a92d16e0c294d79d5b7e6e36280d920018bc902872547"
    with pytest.raises(_config.SweepError, match="no switches to locate"):
        _config.parse_sweep({**base, "integrator": {"locate_switches": True}, "observer": {"sign_eps": 0.05}})


def test_gradient_through_located_switches():
    """Reverse mode through the located step (split times depend on the
    gains, with checkpointing) against central differences, float64: the
    observer of Simulation 1 (a), which switches often from its far start."""
    sc = mrmjax.load_scenario("sim1a")
    integ = mrmjax.RK4(dt=5e-3, locate_switches=True, checkpoint=True)

    def cost(k3):
        p = sc.params.replace(gains=sc.params.gains.replace(k3=k3))
        sol = mrmjax.rollout(p, sc.state0, 1.0, save_every=0.1, integrator=integ, save=lambda p, s, t: s.vhat)
        return jnp.mean(jnp.square(sol.ys))

    k3 = sc.params.gains.k3
    g = float(jax.jit(jax.grad(cost))(k3))
    c = jax.jit(cost)
    d = 1e-5
    fd = (float(c(k3 + d)) - float(c(k3 - d))) / (2 * d)
    plain = mrmjax.RK4(dt=5e-3)
    v_plain = mrmjax.rollout(sc.params, sc.state0, 1.0, save_every=0.1, integrator=plain, save=lambda p, s, t: s.vhat).ys
    v_loc = mrmjax.rollout(sc.params, sc.state0, 1.0, save_every=0.1, integrator=integ, save=lambda p, s, t: s.vhat).ys
    assert float(jnp.max(jnp.abs(v_plain - v_loc))) > 1e-6  # switches were located
    assert np.isfinite(g) and g == pytest.approx(fd, rel=1e-4)
