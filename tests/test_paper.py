"""The paper's scenarios end to end at the spec's defaults (slow: full 20 s)."""

import pytest

import mrmjax
from mrmjax.quantity import observer_error, scenario_metrics, tracking_error


def _run(name, horizon=None):
    sc = mrmjax.load_scenario(name, overrides={"horizon": horizon} if horizon else None)
    sol = mrmjax.simulate(sc.params, sc.state0, sc.horizon, integrator=sc.integrator)
    return sc, sol


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sim1a", "sim1b"])
def test_simulation1_observer_converges(name):
    sc, sol = _run(name, horizon=10.0)
    err = observer_error(sol.ys)
    assert err[-1] <= 1e-3
    assert err[0] > 1.0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sim2", "sim3"])
def test_controllers_converge_from_singular_start(name):
    sc, sol = _run(name)
    h = sol.health
    assert not bool(h.nonfinite) and not bool(h.stalled)
    assert bool(h.damping_active[3]) and float(h.min_w[3]) < 1e-12
    err = tracking_error(sol.ys)
    assert err[0] > 1.5 and err[-1] <= 0.1
    m = scenario_metrics(sol.ts, sol.ys, h, sc.horizon)
    assert m["tracking_error"]["20"] == pytest.approx(err[-1])
    assert m["observer_error"]["10"] <= 1e-3
