"""The paper's scenarios end to end: ``mrmjax reproduce`` (the README's main
job) run once, its files, and the figures it reports pinned to what the
integrator's accuracy supports (slow: four 20 s scenarios)."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

import mrmjax
from mrmjax import cli
from mrmjax.quantity import observer_error, tracking_error

#: Regression pins (the values this code gave, not an independent derivation):
#: what ``mrmjax reproduce`` reports (metrics.json, float64, default integrators),
#: at 2 s (before the observer's non-unique window, spec section 11) and at
#: 20 s (after it), pinned to 1e-4: the default integrator is within 4e-5 of a
#: converged reference outside 3-10 s (docs/integration.md;
#: experiments/convergence.py). At 20 s the observer holds v̂ = Ẋ0 to ~3e-9.
PINNED = {
    "sim1a": ("observer_error", {"2": 0.349447}, 1e-4),
    "sim1b": ("observer_error", {"2": 0.627710}, 1e-4),
    "sim2": ("tracking_error", {"2": 0.188500, "20": 0.040543}, 1e-4),
    "sim3": ("tracking_error", {"2": 0.132168, "20": 0.014803}, 1e-4),
}
FIGURES = {"sim1a": ["fig03_sim1a_observed_x.png", "fig04_sim1a_observed_y.png"],
           "sim1b": ["fig05_sim1b_observed_x.png", "fig06_sim1b_observed_y.png"],
           "sim2": ["fig08_sim2_paths.png", "fig09_sim2_error_x.png", "fig10_sim2_error_y.png",
                    "fig11_sim2_torque_1.png", "fig12_sim2_torque_2.png"],
           "sim3": ["fig13_sim3_paths.png", "fig14_sim3_error_x.png", "fig15_sim3_error_y.png",
                    "fig16_sim3_torque_1.png", "fig17_sim3_torque_2.png"]}


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    """``mrmjax reproduce``, compiled as the rest of the suite (most of XLA's
    optimisations off, tests/conftest.py): its figures at 2 s and 20 s are
    those of XLA's defaults to 3e-8 (docs/testing.md)."""
    out = tmp_path_factory.mktemp("reproduce")
    assert cli.main(["reproduce", "--out", str(out), "--fps", "1"]) == 0  # 21 frames per animation
    return out, json.loads((out / "metrics.json").read_text())


@pytest.mark.slow
def test_reproduce_writes_every_file(reproduced):
    out, metrics = reproduced
    assert sorted(metrics) == ["sim1a", "sim1b", "sim2", "sim3"]
    for name, figs in FIGURES.items():
        assert metrics[name]["figures"] == figs
        for f in figs:
            assert (out / f).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (out / f).stat().st_size > 10_000, f
        data = np.load(out / f"{name}.npz")
        n = 5 if name == "sim1b" else 4
        assert data["t"].shape == (2001,) and data["X"].shape == (2001, n, 2)
    for name in ("sim2", "sim3"):
        assert metrics[name]["animation"] == f"{name}.gif"
        with Image.open(out / f"{name}.gif") as im:
            assert im.format == "GIF" and im.n_frames == 21


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sim1a", "sim1b"])
def test_simulation1_observer_converges(reproduced, name):
    out, metrics = reproduced
    m = metrics[name]
    data = dict(np.load(out / f"{name}.npz"))
    err = observer_error(data)
    assert err[0] > 1.0 and m["observer_error"]["10"] <= 1e-3 and m["observer_error"]["20"] <= 1e-6
    assert m["observer_error"]["end"] == pytest.approx(err[-1])
    key, pins, tol = PINNED[name]
    for t, v in pins.items():
        assert abs(m[key][t] - v) <= tol, (t, m[key][t], v)
    assert not m["nonfinite"] and not m["stalled"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sim2", "sim3"])
def test_controllers_converge_from_singular_start(reproduced, name):
    out, metrics = reproduced
    m = metrics[name]
    assert not m["nonfinite"] and not m["stalled"]
    assert m["damping_active"] and m["min_det_jhat"] < 1e-12
    data = dict(np.load(out / f"{name}.npz"))
    err = tracking_error(data)
    assert err[0] > 1.5
    assert m["tracking_error"]["20"] == pytest.approx(err[-1])
    assert m["observer_error"]["10"] <= 1e-3
    key, pins, tol = PINNED[name]
    for t, v in pins.items():
        assert abs(m[key][t] - v) <= tol, (t, m[key][t], v)


#: The first records of a reproduced run: the adaptive integrator's
#: trajectory up to ``t`` does not depend on the horizon (its steps end at
#: every save time), so the reproduction's first 0.5 s are those of a 0.5 s run
#: (bit for bit, measured), and these checks reuse its programs.
STIFF_START = 0.5  # s: the stiff, singular start is the first 50 ms


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sim1a", "sim2", "sim3"])
def test_adaptive_agrees_with_fixed_schedule(reproduced, name):
    """The default adaptive integrator (the reproduction's run) and a hand-set
    RK4 schedule (spec section 7) agree through the stiff, singular start;
    the adaptive one takes fewer steps over the horizon than the schedule
    would. For Simulation 2, float32 too."""
    out, metrics = reproduced
    sc = mrmjax.load_scenario(name)
    h_start = 1e-5 if name == "sim3" else 2.5e-5
    fixed = mrmjax.RK4(dt=1e-4, schedule=((1.0, h_start),))
    b = mrmjax.simulate(sc.params, sc.state0, STIFF_START, save_every=sc.save_every, integrator=fixed)
    assert not bool(b.health.nonfinite)
    assert int(b.health.accepted_steps) == round(STIFF_START / h_start)
    schedule_steps = round(1.0 / h_start) + round((sc.horizon - 1.0) / 1e-4)  # the schedule over the whole horizon
    assert metrics[name]["accepted_steps"] < schedule_steps
    key = "vhat" if name == "sim1a" else "X"
    data = np.load(out / f"{name}.npz")
    n = b.ys[key].shape[0]
    assert np.asarray(b.ts)[-1] == pytest.approx(data["t"][n - 1])
    a = data[key][:n]
    np.testing.assert_allclose(a, b.ys[key], atol=2e-3)
    np.testing.assert_allclose(a[-1], b.ys[key][-1], atol=5e-4)
    if name == "sim2":
        # float32 through the stiff start with the default integrator: finite, not
        # stalled, close to float64, and (the tolerance floor keeps it from
        # collapsing) fewer steps than the schedule, with few rejected.
        sc32 = mrmjax.load_scenario("sim2", dtype=jnp.float32)
        c = mrmjax.simulate(sc32.params, sc32.state0, STIFF_START, integrator=sc32.integrator)
        assert c.ys["X"].dtype == jnp.float32 and not bool(c.health.nonfinite) and not bool(c.health.stalled)
        assert int(c.health.accepted_steps) < int(b.health.accepted_steps) // 4
        assert int(c.health.rejected_steps) < int(c.health.accepted_steps) // 4
        assert np.abs(a - np.asarray(c.ys["X"], np.float64)).max() < 1e-2


@pytest.mark.slow
def test_adaptive_stall_is_reported(reproduced):
    """A start stiffer than the step floor allows stalls the trajectory: NaN
    and a flag. With α = 1e10 the stability limit asks for steps far below
    ``h_min`` = 1e-11 s at once; the paper's α = 20 runs through its stiff
    start with steps down to ~1.6e-6 s. Simulation 3's reproduction program
    (its horizon and integrator): the run stops in its first interval."""
    sc = mrmjax.load_scenario("sim3")
    stiff = sc.params.replace(gains=sc.params.gains.replace(alpha=jnp.asarray(1e10)))
    sol = mrmjax.simulate(stiff, sc.state0, sc.horizon, save_every=sc.save_every, integrator=sc.integrator)
    assert bool(sol.health.stalled) and bool(sol.health.nonfinite)
    assert int(sol.health.accepted_steps) == 0 and np.all(np.isnan(np.asarray(sol.final.q)))
