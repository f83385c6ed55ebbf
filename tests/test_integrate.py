"""Integrators: RK4 order, adaptive vs fixed on the paper scenarios, health."""

import jax.numpy as jnp
import numpy as np
import pytest

import mrmjax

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

    def final(n):
        sol = mrmjax.simulate(sc.params, sc.state0, 0.1, save_every=0.1, integrator=mrmjax.RK4(dt=0.1 / n))
        return np.asarray(sol.final.q)

    ref = final(1280)
    ns = [20, 40, 80]
    errs = [np.abs(final(n) - ref).max() for n in ns]
    slope = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    assert 3.6 < slope < 4.8, (errs, slope)


@pytest.mark.parametrize("name", ["sim1a", "sim2", "sim3"])
def test_adaptive_agrees_with_fixed_schedule(name):
    """The adaptive integrator and a hand-set RK4 schedule (spec section 7) agree
    through the stiff, singular start."""
    sc = mrmjax.load_scenario(name)
    horizon = 1.5
    fixed = mrmjax.RK4(dt=1e-4, schedule=((1.0, 1e-5 if name == "sim3" else 2.5e-5),))
    a = mrmjax.simulate(sc.params, sc.state0, horizon, integrator=sc.integrator)
    b = mrmjax.simulate(sc.params, sc.state0, horizon, integrator=fixed)
    assert not bool(a.health.nonfinite) and not bool(b.health.nonfinite)
    assert int(a.health.accepted_steps) < int(b.health.accepted_steps)
    key = "vhat" if name == "sim1a" else "X"
    np.testing.assert_allclose(a.ys[key], b.ys[key], atol=2e-3)
    np.testing.assert_allclose(a.ys[key][-1], b.ys[key][-1], atol=5e-4)


def test_fixed_rk4_at_1e3_diverges_and_is_reported(sim2):
    """Spec section 7: plain RK4 at 1e-3 diverges within a few steps; the
    rollout says so as a value."""
    sol = mrmjax.simulate(sim2.params, sim2.state0, 0.05, save_every=0.01, integrator=mrmjax.RK4(dt=1e-3))
    assert bool(sol.health.nonfinite)
    assert bool(sol.health.damping_active[3]) and float(sol.health.min_w[3]) < 1e-12


def test_adaptive_stall_is_reported(sim3):
    """A step floor the stiff start of Simulation 3 cannot meet (its smallest
    steps are ~1.6e-6 s) stalls the trajectory: NaN and a flag."""
    opts = mrmjax.Adaptive(h_min=2e-5)
    sol = mrmjax.simulate(sim3.params, sim3.state0, 0.05, integrator=opts)
    assert bool(sol.health.stalled) and bool(sol.health.nonfinite)
    assert np.all(np.isnan(np.asarray(sol.final.q)))
    # 1.5 s, the program of test_adaptive_agrees_with_fixed_schedule[sim3].
    ok = mrmjax.simulate(sim3.params, sim3.state0, 1.5, integrator=mrmjax.Adaptive())
    assert not bool(ok.health.stalled) and float(ok.health.min_step) < 2e-5


def test_adaptive_float32(sim2):
    """float32 through the stiff start with the default integrator: finite, and
    about as many steps as float64 (the tolerance floor keeps it from collapsing)."""
    sc32 = mrmjax.load_scenario("sim2", dtype=jnp.float32)
    # 0.05 s (the singular start's stiffest stretch), the program tests/test_cli.py simulates.
    a = mrmjax.simulate(sim2.params, sim2.state0, 0.05, save_every=0.01, integrator=sim2.integrator)
    b = mrmjax.simulate(sc32.params, sc32.state0, 0.05, save_every=0.01, integrator=sc32.integrator)
    assert not bool(b.health.nonfinite) and not bool(b.health.stalled)
    assert int(b.health.accepted_steps) < 2 * int(a.health.accepted_steps)
    assert np.abs(np.asarray(a.ys["X"]) - np.asarray(b.ys["X"], np.float64)).max() < 1e-2


def test_segments_plan():
    plan = mrmjax._integrate.segments(mrmjax.RK4(dt=1e-3, schedule=((1.0, 3e-5),)), 2.0, 0.01)
    assert plan == [(100, 334, 0.01 / 334), (100, 10, 0.01 / 10)]
