"""Integrators: RK4 order, adaptive vs fixed on the paper scenarios, health."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax
from mrmjax.solvers._field import system_for
from mrmjax.solvers._integrate import fusion_barrier, rk4_step

SMOOTH_OBS = {"observer": {"sign_eps": 0.2}}


def _final_vhat(sc, dt, horizon=1.0):
    sol = mrmjax.simulate(sc.params, sc.state0, horizon, save_every=0.1, integrator=mrmjax.RK4(dt=dt))
    return np.asarray(sol.final.vhat)


def test_rk4_order_on_smooth_scenario():
    """Fourth order on a smooth vector field (observer with tanh sign)."""
    sc = mrmjax.load_scenario("sim1a", overrides={"observer": {"sign_eps": 2.0}})
    ref = _final_vhat(sc, 0.1 / 640)
    dts = [0.1 / 5, 0.1 / 10, 0.1 / 20]
    errs = [np.abs(_final_vhat(sc, dt) - ref).max() for dt in dts]
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert 3.7 < slope < 4.3, (errs, slope)


def test_rk4_order_with_controller(smooth_sim2):
    """Order 4 for the closed loop (controller 29) over a short smooth stretch."""
    init = {"q": smooth_sim2.config["initial"]["q"], "ahat_k": [1.0, 1.2], "ahat_d": [1.61, 0.6, 0.36]}
    sc = mrmjax.load_scenario("sim2", overrides={"initial": init, "gains": {"k4": 1.0, "gamma1": 0.1}, **SMOOTH_OBS})

    # The rollout's RK4 step on the rollout's field, n steps of 0.1/n in one
    # program (the step count and size traced, so one compilation serves all).
    field = system_for(sc.params).fixed

    @jax.jit
    def final_q(n):
        h = 0.1 / n
        y = jax.lax.fori_loop(0, n, lambda i, y: rk4_step(field.rates, y, i * h, h, fusion_barrier)[0],
                              field.to_y(sc.state0))
        return field.to_state(y, sc.state0).q

    final = lambda n: np.asarray(final_q(jnp.asarray(n)))
    # The same as the rollout's fixed-step RK4 (simulate) to round-off.
    sol = mrmjax.simulate(sc.params, sc.state0, 0.1, save_every=0.1, integrator=mrmjax.RK4(dt=0.1 / 20))
    np.testing.assert_allclose(final(20), np.asarray(sol.final.q), rtol=0, atol=1e-12)
    ref = final(1280)
    ns = [20, 40, 80]
    errs = [np.abs(final(n) - ref).max() for n in ns]
    slope = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    assert 3.6 < slope < 4.8, (errs, slope)


def test_fixed_rk4_at_1e3_diverges_and_is_reported(sim2):
    """Spec section 7: plain RK4 at 1e-3 diverges within a few steps; the
    rollout says so as a value."""
    sol = mrmjax.simulate(sim2.params, sim2.state0, 0.05, save_every=0.01, integrator=mrmjax.RK4(dt=1e-3))
    assert bool(sol.health.nonfinite)
    assert bool(sol.health.damping_active[3]) and float(sol.health.min_w[3]) < 1e-12


def test_segments_plan():
    plan = mrmjax.solvers._integrate.segments(mrmjax.RK4(dt=1e-3, schedule=((1.0, 3e-5),)), 2.0, 0.01)
    assert plan == [(100, 334, 0.01 / 334), (100, 10, 0.01 / 10)]


# -- the located adaptive step (Adaptive(locate_switches=True), the default) --------------------------------

def _bang_bang_field(damping=0.0, drive=0.0):
    """x'' = -sgn(x) - damping x' + drive as (f, switching, ∂σ̈/∂sgn) for :func:`located_dp5_step`."""
    held = lambda x, signs: jnp.sign(x) if signs is None else jnp.where(jnp.isnan(signs), jnp.sign(x), signs)

    def f(y, t, signs=None):
        return jnp.stack([y[1], -held(y[0], None if signs is None else signs[0]) - damping * y[1] + drive]), None

    def switching(y, t, signs):
        s = held(y[0], None if signs is None else signs[0])
        return y[:1], y[1:], (-s - damping * y[1] + drive)[None]

    return f, switching, -jnp.eye(1)


def _run_located(f, switching, gain, y0, t_end, h, h_switch_min=1e-4, mode=None):
    from mrmjax.solvers._integrate import located_dp5_step

    def body(c):
        y, t, mode, n = c
        y1, _, _, h_t, mode = located_dp5_step(f, switching, gain, y, t, jnp.minimum(h, t_end - t), mode, h_switch_min)
        return y1, t + h_t, mode, n + 1

    mode = (jnp.full((1,), jnp.nan), jnp.zeros((1,), bool)) if mode is None else mode
    y, t, mode, n = jax.lax.while_loop(lambda c: c[1] < t_end, body, (y0, jnp.asarray(0.0), mode, 0))
    return y, mode, n


def test_located_dp5_is_exact_on_piecewise_quadratics():
    """x'' = -sgn(x): every arc is a quadratic, which DP5 integrates exactly, and
    so does the switch location (a quadratic's zero): seven crossings, none on
    a step boundary, each ending its own step, exact to round-off; plain DP5 at
    the same step is not."""
    from mrmjax.solvers._integrate import dp5_step
    from tests.test_switches import _bang_bang

    f, switching, gain = _bang_bang_field()
    h, t_end, x0 = 0.1, 20.0, 1.0
    y, _, n = jax.jit(lambda y0: _run_located(f, switching, gain, y0, t_end, h))(jnp.array([x0, 0.0]))
    np.testing.assert_allclose(np.asarray(y), _bang_bang(x0, t_end), atol=1e-11)
    assert 200 < int(n) <= 200 + 7  # steps of 0.1 s, each of the 7 crossings ending one
    plain = jax.lax.fori_loop(0, 200, lambda k, y: dp5_step(lambda y_, t_: f(y_, t_), y, k * h, h)[0],
                              jnp.array([x0, 0.0]))
    assert np.max(np.abs(np.asarray(plain) - _bang_bang(x0, t_end))) > 1e-4


def test_located_dp5_slides_with_the_filippov_sign():
    """x'' = -sgn(x) - 2x' + 0.5 from x = 0.2: ever faster switches (each
    located, finitely many before t* ≈ 6 s) end on x = x' = 0, where the
    Filippov solution slides with sgn = 0.5. The step then holds that value:
    x stays at 0 to round-off at the full step, where sampling the sign
    (plain DP5) chatters."""
    from mrmjax.solvers._integrate import dp5_step

    f, switching, gain = _bang_bang_field(damping=2.0, drive=0.5)
    h = 0.01
    run = jax.jit(lambda y0, mode: _run_located(f, switching, gain, y0, 10.0, h, mode=mode))
    y, mode, _ = run(jnp.array([0.2, 0.0]), None)
    held, sliding = mode
    assert bool(sliding[0]) and float(held[0]) == pytest.approx(0.5, abs=1e-9)
    assert np.max(np.abs(np.asarray(y))) < 1e-10
    y, mode, n = run(y, mode)  # 10 s more, sliding: full steps (and a round-off sliver), no switch
    assert int(n) <= 1001 and bool(mode[1][0]) and np.max(np.abs(np.asarray(y))) < 1e-10
    plain = jax.lax.fori_loop(0, 1000, lambda k, y: dp5_step(lambda y_, t_: f(y_, t_), y, k * h, h)[0],
                              jnp.array([0.2, 0.0]))
    assert np.max(np.abs(np.asarray(plain))) > 1e-6


def test_default_adaptive_converges_on_simulation_1_before_3_s():
    """Simulation 1 (a) up to 1 s (before its non-unique window, spec section 11),
    the team and a copy with v̂(0) moved, under vmap: the default integrator
    is within 1e-5 of located RK4 at 5e-5 s (measured 3.5e-9 and 2.4e-6; at 6.25e-5 s
    that RK4 is ≈ 2e-6 from plain RK4 at 1e-6 s before 3 s,
    experiments/convergence.py). The adaptive step that samples the sign at
    5e-4 s (the old default, ``Adaptive(locate_switches=False, h_max=5e-4)``)
    is 2.4e-4 away."""
    sc = mrmjax.load_scenario("sim1a")
    states = jax.tree.map(lambda a: jnp.stack([a, a]), sc.state0)
    states = states.replace(vhat=states.vhat.at[1].add(0.3))

    def run(integ):
        one = lambda s: mrmjax.rollout(sc.params, s, 1.0, save_every=0.05, integrator=integ,
                                       save=lambda p, s, t: s.vhat).ys
        return np.asarray(jax.jit(jax.vmap(one))(states))

    ref = run(mrmjax.RK4(dt=5e-5, locate_switches=True))
    assert np.abs(run(mrmjax.Adaptive()) - ref).max() < 1e-5


def test_dp5_stages_in_a_loop_equal_the_unrolled_step():
    """``unroll=False`` (every robot's adaptive step: its field traced once)
    is the same Dormand–Prince step as the unrolled one, to round-off, on a
    pytree field whose every stage matters (y' = A y + sin 3t, w' = -w u_1), with
    an embedded error estimate of order h^5."""
    from mrmjax.solvers._integrate import dp5_step
    a = jnp.array([[-0.3, 2.0], [-1.1, -0.2]])
    f = lambda y, t: ({"u": a @ y["u"] + jnp.sin(3 * t), "w": -y["w"] * y["u"][0]}, None)
    y0 = {"u": jnp.array([0.7, -0.4]), "w": jnp.array([1.3])}
    both = jax.jit(lambda h: [dp5_step(f, y0, 0.2, h, unroll)[:2] for unroll in (True, False)])
    errs = []
    for h in (0.2, 0.1):
        (y1, e1), (y2, e2) = both(jnp.asarray(h))
        for x, z in zip(jax.tree.leaves((y1, e1)), jax.tree.leaves((y2, e2))):
            np.testing.assert_allclose(x, z, rtol=1e-14, atol=1e-15)
        errs.append(float(jnp.max(jnp.abs(e1["u"]))))
    assert 16 < errs[0] / errs[1] < 64  # the embedded estimate is O(h^5)


def test_rk4_stages_in_a_loop_equal_the_closed_form_step():
    """``unroll=False`` (one team's fixed step: its field traced once) and the
    unrolled RK4 step are both RK4's closed form: on the linear part y' = A y,
    ``y1 = (I + hA + (hA)²/2 + (hA)³/6 + (hA)⁴/24) y0``; on s' = t³ RK4 is
    Simpson's rule, exact (the stages' times). With the fusion barrier, and in
    float32 with a Python-number and an integer step (the state's dtype kept).
    (The located step's sub-steps take the same stages: batch-minor, apart,
    against ``vmap`` of one team's, in a loop, in tests/test_switches.py.)"""
    a = jnp.array([[-0.3, 2.0, 0.1], [-1.1, -0.2, 0.5], [0.4, -0.7, -0.9]])

    def f(y, t):
        x = jnp.concatenate([y["u"], y["w"]])
        return {"u": a[:2] @ x, "w": a[2:] @ x, "s": jnp.reshape(t**3, (1,))}, None

    y0 = {"u": jnp.array([0.7, -0.4]), "w": jnp.array([1.3]), "s": jnp.array([0.25])}
    t0, h = 0.2, 0.15
    ha = h * np.asarray(a)
    exact = sum(np.linalg.matrix_power(ha, k) / math.factorial(k) for k in range(5)) @ np.array([0.7, -0.4, 1.3])
    exact_s = 0.25 + ((t0 + h) ** 4 - t0**4) / 4
    both = jax.jit(lambda: [rk4_step(f, y0, t0, h, fusion_barrier, unroll=u)[0] for u in (True, False)])
    for y1 in both():
        np.testing.assert_allclose(np.concatenate([y1["u"], y1["w"]]), exact, rtol=1e-14, atol=1e-15)
        np.testing.assert_allclose(y1["s"], [exact_s], rtol=1e-14)
    y32 = jax.tree.map(lambda v: v.astype(jnp.float32), y0)
    f32 = lambda y, t: (jax.tree.map(lambda v: v.astype(jnp.float32), f(y, t)[0]), None)
    for step in (h, 1):
        got = [rk4_step(f32, y32, jnp.float32(t0), step, unroll=u)[0] for u in (True, False)]
        assert {v.dtype for g in got for v in jax.tree.leaves(g)} == {jnp.dtype(jnp.float32)}
        for x, z in zip(jax.tree.leaves(got[0]), jax.tree.leaves(got[1])):
            np.testing.assert_allclose(x, z, rtol=2e-6)
