"""Figures from saved trajectories: 3-D paths for a 3-D task, the paper's 2-D
figures unchanged (synthetic data; no rollout)."""

import numpy as np
import pytest

from mrmjax import _plots


def _data(n_x, n_agents=3, n_t=50):
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 2.0, n_t)
    x0 = np.stack([np.cos(t), np.sin(t), 0.1 * t][:n_x], -1)
    return {"t": t, "X0": x0, "Xd0": np.gradient(x0, t, axis=0), "X": x0[:, None] + 0.05 * rng.normal(size=(n_t, n_agents, n_x)),
            "vhat": rng.normal(size=(n_t, n_agents, n_x)), "tau": rng.normal(size=(n_t, n_agents, n_x))}


@pytest.mark.parametrize("n_x", [2, 3])
def test_controller_figures_in_the_task_dimension(tmp_path, monkeypatch, n_x):
    """A 3-D task: the path figure on a 3-D axes, an error figure per axis
    X, Y, Z and a torque figure per joint, numbered on; 2-D: the paper's five.
    Only the path figure is rendered (the rest is what the slow paper test renders)."""
    kinds = []

    def record(fig, path):
        kinds.append(fig.axes[0].name)
        if not kinds[1:]:
            return save(fig, path)
        _plots._plt().close(fig)
        return path.name

    save = _plots._save
    monkeypatch.setattr(_plots, "_save", record)
    files = _plots.controller_figures("s", _data(n_x), tmp_path, "c29", 8)
    if n_x == 2:
        assert files == ["fig08_s_paths.png", "fig09_s_error_x.png", "fig10_s_error_y.png", "fig11_s_torque_1.png",
                         "fig12_s_torque_2.png"]
        assert kinds == ["rectilinear"] * 5
    else:
        assert files == ["fig08_s_paths.png", "fig09_s_error_x.png", "fig10_s_error_y.png", "fig11_s_error_z.png",
                         "fig12_s_torque_1.png", "fig13_s_torque_2.png", "fig14_s_torque_3.png"]
        assert kinds == ["3d"] + ["rectilinear"] * 6
    assert (tmp_path / files[0]).read_bytes()[:4] == b"\x89PNG"
    obs = _plots.observer_figures("s", _data(n_x), tmp_path, "a", 3)
    assert obs == [f"fig{3 + a:02d}_s_observed_{c}.png" for a, c in enumerate("xyz"[:n_x])]
