"""The paper's scenarios end to end: ``mrmjax reproduce`` (the README's main
job) run once, its files, and the figures it reports pinned to what the
integrator's accuracy supports (slow: four 20 s scenarios)."""

import json

import numpy as np
import pytest
from PIL import Image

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
