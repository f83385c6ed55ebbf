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
    """Figs. 3-6: observed velocity per axis (X, Y; and Z for a 3-D task), all
    agents, with the leader's."""
    plt, t, files = _plt(), data["t"], []
    for axis, label in enumerate("XYZ"[:data["vhat"].shape[-1]]):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for i in range(data["vhat"].shape[1]):
            ax.plot(t, data["vhat"][:, i, axis], lw=1, label=f"agent {i + 1}")
        ax.plot(t, data["Xd0"][:, axis], "k--", lw=1, label="leader")
        ax.set(xlabel="t [s]", ylabel=f"$\\hat v_{{{label.lower()}}}$ [m/s]",
               title=f"Fig. {first_fig + axis}: observed {label}-axis velocity, graph ({graph_label})")
        ax.legend(fontsize=7, ncol=3)
        files.append(_save(fig, out / f"fig{first_fig + axis:02d}_{name}_observed_{label.lower()}.png"))
    return files


def controller_figures(name: str, data: dict, out: pathlib.Path, label: str, first_fig: int) -> list[str]:
    """Figs. 8-12 (controller 29) or 13-17 (controller 43), the same for any
    law (``label``, :attr:`mrmjax.laws.Law.label`, titles them): end-effector
    paths (in 3-D for a 3-D task), the tracking error per axis, the torque per joint."""
    plt, t, files = _plt(), data["t"], []
    n, n_x = data["X"].shape[1], data["X"].shape[2]
    law = label

    if n_x == 3:
        fig = plt.figure(figsize=(6, 5.5))
        ax = fig.add_subplot(projection="3d")
    else:
        fig, ax = plt.subplots(figsize=(5, 5))
    for i in range(n):
        ax.plot(*data["X"][:, i].T, lw=1, label=f"agent {i + 1}")
        ax.plot(*data["X"][:1, i].T, "o", ms=4, color=ax.lines[-1].get_color())
    ax.plot(*data["X0"].T, "k--", lw=1.2, label="desired")
    if n_x == 3:
        ax.set(xlabel="X [m]", ylabel="Y [m]", zlabel="Z [m]", title=f"Fig. {first_fig}: tracking by {law}")
        ax.set_box_aspect(np.ptp(np.concatenate([data["X"].reshape(-1, 3), data["X0"]]), axis=0) + 1e-9)
    else:
        ax.set(xlabel="X [m]", ylabel="Y [m]", aspect="equal", title=f"Fig. {first_fig}: tracking by {law}")
    ax.legend(fontsize=7)
    files.append(_save(fig, out / f"fig{first_fig:02d}_{name}_paths.png"))

    for axis, label in enumerate("XYZ"[:n_x]):
        fig, ax = plt.subplots(figsize=(6, 3.6))
        for i in range(n):
            ax.plot(t, data["X"][:, i, axis] - data["X0"][:, axis], lw=1, label=f"agent {i + 1}")
        ax.axhline(0, color="k", lw=0.5)
        ax.set(xlabel="t [s]", ylabel=f"{label}$_i - ${label}$_0$ [m]",
               title=f"Fig. {first_fig + 1 + axis}: {label}-axis tracking error, {law}")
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
        number = first_fig + 1 + n_x + joint
        ax.set(xlabel="t [s]", ylabel=f"$\\tau_{joint + 1}$ [N·m]",
               title=f"Fig. {number}: torque of joint {joint + 1}, {law} (axis fits t ≥ 1 s)")
        ax.legend(fontsize=7)
        files.append(_save(fig, out / f"fig{number:02d}_{name}_torque_{joint + 1}.png"))
    return files
