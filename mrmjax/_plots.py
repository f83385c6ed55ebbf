"""The paper's figures from saved trajectories. matplotlib is imported here,
lazily, only when a figure is drawn."""

from __future__ import annotations

import pathlib

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: pathlib.Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path.name


def observer_figures(name: str, data: dict, out: pathlib.Path, graph_label: str, first_fig: int) -> list[str]:
    """Figs. 3-6: observed velocity per axis, all agents, with the leader's."""
    plt, t, files = _plt(), data["t"], []
    for axis, label in enumerate("XY"):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for i in range(data["vhat"].shape[1]):
            ax.plot(t, data["vhat"][:, i, axis], lw=1, label=f"agent {i + 1}")
        ax.plot(t, data["Xd0"][:, axis], "k--", lw=1, label="leader")
        ax.set(xlabel="t [s]", ylabel=f"$\\hat v_{{{label.lower()}}}$ [m/s]",
               title=f"Fig. {first_fig + axis}: observed {label}-axis velocity, graph ({graph_label})")
        ax.legend(fontsize=7, ncol=3)
        files.append(_save(fig, out / f"fig{first_fig + axis:02d}_{name}_observed_{label.lower()}.png"))
    return files


def controller_figures(name: str, data: dict, out: pathlib.Path, controller: str, first_fig: int) -> list[str]:
    """Figs. 8-12 (controller 29) or 13-17 (controller 43): end-effector paths,
    X and Y tracking errors, torques of joints 1 and 2."""
    plt, t, files = _plt(), data["t"], []
    n = data["X"].shape[1]
    law = "(29)" if controller == "c29" else "(43)"

    fig, ax = plt.subplots(figsize=(5, 5))
    for i in range(n):
        ax.plot(data["X"][:, i, 0], data["X"][:, i, 1], lw=1, label=f"agent {i + 1}")
        ax.plot(data["X"][0, i, 0], data["X"][0, i, 1], "o", ms=4, color=ax.lines[-1].get_color())
    ax.plot(data["X0"][:, 0], data["X0"][:, 1], "k--", lw=1.2, label="desired")
    ax.set(xlabel="X [m]", ylabel="Y [m]", aspect="equal", title=f"Fig. {first_fig}: tracking by controller {law}")
    ax.legend(fontsize=7)
    files.append(_save(fig, out / f"fig{first_fig:02d}_{name}_paths.png"))

    for axis, label in enumerate("XY"):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for i in range(n):
            ax.plot(t, data["X"][:, i, axis] - data["X0"][:, axis], lw=1, label=f"agent {i + 1}")
        ax.axhline(0, color="k", lw=0.5)
        ax.set(xlabel="t [s]", ylabel=f"{label}$_i - ${label}$_0$ [m]",
               title=f"Fig. {first_fig + 1 + axis}: {label}-axis tracking error, controller {law}")
        ax.legend(fontsize=7)
        files.append(_save(fig, out / f"fig{first_fig + 1 + axis:02d}_{name}_error_{label.lower()}.png"))

    for joint in range(data["tau"].shape[2]):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for i in range(n):
            ax.plot(t, data["tau"][:, i, joint], lw=1, label=f"agent {i + 1}")
        after = t >= 1.0
        lim = np.nanmax(np.abs(data["tau"][after, :, joint])) * 1.2 if after.any() else None
        if lim and np.isfinite(lim):
            ax.set_ylim(-lim, lim)
        ax.set(xlabel="t [s]", ylabel=f"$\\tau_{joint + 1}$ [N·m]",
               title=f"Fig. {first_fig + 3 + joint}: torque of joint {joint + 1}, controller {law} (axis fits t ≥ 1 s)")
        ax.legend(fontsize=7)
        files.append(_save(fig, out / f"fig{first_fig + 3 + joint:02d}_{name}_torque_{joint + 1}.png"))
    return files
