"""Animations of a team: each arm's links and joints (the robot model's
:meth:`~mrmjax.robots.Robot.joint_positions`), the leader's path, each end
effector's trail, time and tracking error on screen; 2-D, or 3-D for a spatial
task. GIF through matplotlib's Pillow writer; MP4 through ffmpeg where it exists (on
``PATH``, or the binary of the ``imageio-ffmpeg`` wheel where that is installed).

The figure is drawn once; each frame moves the same artists (``set_data``),
blits them onto the saved background and hands the canvas to the writer.
"""

from __future__ import annotations

import pathlib
import shutil
import time

import jax
import numpy as np

WRITERS = (".gif", ".mp4")


class AnimationError(ValueError):
    """An animation that cannot be written as asked (format, missing ffmpeg, run folder)."""


def ffmpeg() -> str | None:
    """The ffmpeg binary MP4s are written with: ``ffmpeg`` on ``PATH``, else the one
    the ``imageio-ffmpeg`` wheel ships (``pip install imageio-ffmpeg``), else None."""
    found = shutil.which("ffmpeg")
    if found is None:
        try:
            import imageio_ffmpeg
            found = imageio_ffmpeg.get_ffmpeg_exe()
        except (ImportError, RuntimeError):  # not installed, or its binary missing
            return None
    return found


def check_output(out) -> pathlib.Path:
    """``out`` as a path, or :class:`AnimationError` for a format this machine cannot write
    (raised before anything is simulated)."""
    out = pathlib.Path(out)
    if out.suffix.lower() not in WRITERS:
        raise AnimationError(f"--out {out}: write a .gif (Pillow, always available) or an .mp4 (needs ffmpeg)")
    if out.suffix.lower() == ".mp4" and ffmpeg() is None:
        raise AnimationError(f"--out {out}: MP4 needs ffmpeg, which this machine lacks (put it on PATH, e.g. "
                             "Debian: apt-get install ffmpeg, or pip install imageio-ffmpeg); write a .gif instead")
    return out


def frame_indices(t: np.ndarray, fps: float) -> np.ndarray:
    """The samples nearest to ``0, 1/fps, 2/fps, ...`` up to the last sample time."""
    t = np.asarray(t, float)
    want = np.arange(int(np.floor(t[-1] * fps + 1e-9)) + 1) / fps
    return np.clip(np.searchsorted(t, want - 1e-9), 0, len(t) - 1)


def arm_points(robot, q: np.ndarray, a_k: np.ndarray, base: np.ndarray, rotation=None) -> np.ndarray:
    """(F, N, P, n_x): every agent's drawing points at each of ``q``'s (F, N, n_q)
    frames, true kinematic parameters ``a_k`` (N, n_k), at the base poses: rotated
    by ``rotation`` (N, n_x, n_x; None: none) and moved by the offsets ``base`` (N, n_x)."""
    per_team = jax.vmap(robot.joint_positions)
    pts = np.asarray(jax.jit(jax.vmap(per_team, in_axes=(0, None)))(np.asarray(q), np.asarray(a_k)))
    if rotation is not None:
        pts = np.einsum("nij,fnpj->fnpi", np.asarray(rotation), pts)
    return pts + np.asarray(base)[None, :, None, :]


def _gif_writer(fps: float, colours):
    """matplotlib's Pillow writer, fed the canvas as it stands (the caller has
    blitted the frame) instead of a full redraw. Every frame is mapped onto one
    palette, so the GIF stores only what changed between frames: ramps from
    white to each of ``colours`` (RGB in [0, 1]; antialiased and translucent
    lines) and a grey ramp, the rest taken from the first frame grabbed."""
    from matplotlib import animation
    from PIL import Image

    ramps = [np.linspace(1.0, 0.0, 16)[:, None] * np.ones(3)]
    ramps += [1.0 - a[:, None] * (1.0 - np.asarray(c)[None]) for c in colours for a in [np.linspace(0.1, 1.0, 12)]]
    fixed = (np.concatenate(ramps) * 255).round().astype(np.uint8)

    class Writer(animation.PillowWriter):
        palette = None

        def grab_frame(self, **savefig_kwargs):
            im = Image.frombuffer("RGBA", self.fig.canvas.get_width_height(), self.fig.canvas.buffer_rgba(),
                                  "raw", "RGBA", 0, 1).convert("RGB")
            if self.palette is None:
                rest = np.asarray(im.quantize(colors=256 - len(fixed)).getpalette()[:3 * (256 - len(fixed))])
                self.palette = Image.new("P", (1, 1))
                self.palette.putpalette(np.concatenate([fixed.ravel(), rest]).astype(np.uint8).tolist())
            self._frames.append(im.quantize(palette=self.palette, dither=Image.Dither.NONE))

    return Writer(fps=fps)


def _mp4_writer(fps: float):
    """matplotlib's ffmpeg writer, fed the canvas's RGBA buffer as it stands (the
    caller has blitted the frame) instead of a full redraw per frame."""
    from matplotlib import animation

    class Writer(animation.FFMpegWriter):
        def grab_frame(self, **savefig_kwargs):
            self._proc.stdin.write(self.fig.canvas.buffer_rgba())

    return Writer(fps=fps)


def render(out, t: np.ndarray, x: np.ndarray, x0: np.ndarray, points: np.ndarray, *, fps: float = 25.0,
           title: str = "", dpi: int = 80) -> dict:
    """Write the animation of frames ``t`` (F,): end effectors ``x`` (F, N, d),
    leader ``x0`` (F, d), arms ``points`` (F, N, P, d), ``d`` = 2 or 3.
    Returns ``{"frames", "seconds", "file"}``."""
    from mrmjax._plots import _plt

    out = check_output(out)
    plt = _plt()
    t0 = time.perf_counter()
    n_frames, n, _, dim = points.shape
    err = np.max(np.linalg.norm(x - x0[:, None], axis=-1), axis=-1)
    every = np.concatenate([points.reshape(-1, dim), x0])
    every = every[np.all(np.isfinite(every), axis=1)]
    lo, hi = (every.min(0), every.max(0)) if len(every) else (-np.ones(dim), np.ones(dim))
    pad = 0.06 * max(float(np.max(hi - lo)), 1e-3)
    lo, hi = lo - pad, hi + pad

    fig = plt.figure(figsize=(5.2, 5.2), dpi=dpi)
    if dim == 3:
        ax = fig.add_subplot(projection="3d")
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]), xlabel="X [m]", ylabel="Y [m]",
               zlabel="Z [m]")
        ax.set_box_aspect(tuple(hi - lo))
        text = ax.text2D(0.02, 0.97, "", transform=ax.transAxes, fontsize=9, va="top", family="monospace")
        line = lambda *a, **k: ax.plot([], [], [], *a, **k)[0]
        put = lambda art, p: art.set_data_3d(p[:, 0], p[:, 1], p[:, 2])
    else:
        ax = fig.add_subplot()
        ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), xlabel="X [m]", ylabel="Y [m]", aspect="equal")
        text = ax.text(0.02, 0.98, "", transform=ax.transAxes, fontsize=9, va="top", family="monospace")
        line = lambda *a, **k: ax.plot([], [], *a, **k)[0]
        put = lambda art, p: art.set_data(p[:, 0], p[:, 1])
    ax.plot(*x0.T, "k--", lw=1, label="leader")
    ax.set_title(title, fontsize=10)
    trails = [line("-", color=f"C{i}", lw=1, alpha=0.6) for i in range(n)]
    # Agent 1 widest, drawn first: arms that coincide (a converged team on one base) all show.
    arms = [line("-o", color=f"C{i}", lw=1.5 + 4.5 * (n - 1 - i) / max(n - 1, 1), ms=4, label=f"agent {i + 1}")
            for i in range(n)]
    leader = line("k*", ms=10)
    moving = trails + arms + [leader, text, ax.legend(loc="lower right", fontsize=7)]  # the legend over the arms
    fig.tight_layout()

    def frame(k):
        put(leader, x0[k:k + 1])
        for i in range(n):
            put(arms[i], points[k, i])
            put(trails[i], x[:k + 1, i])
        text.set_text(f"t = {t[k]:6.2f} s\nmax‖Xᵢ − X₀‖ = {err[k]:.3g} m")

    gif = out.suffix.lower() == ".gif"
    from matplotlib.colors import to_rgb

    writer = _gif_writer(fps, [to_rgb(f"C{i}") for i in range(n)]) if gif else _mp4_writer(fps)
    out.parent.mkdir(parents=True, exist_ok=True)
    canvas = fig.canvas
    for a in moving:
        a.set_animated(True)
    with plt.rc_context({} if gif else {"animation.ffmpeg_path": ffmpeg()}), writer.saving(fig, str(out), dpi):
        canvas.draw()  # the still background, once (after the writer's set-up, which may round the size)
        background = canvas.copy_from_bbox(fig.bbox)
        if gif:  # the palette from the last frame, which has every trail
            frame(n_frames - 1)
            for a in moving:
                ax.draw_artist(a)
            writer.grab_frame()
            writer._frames.clear()
        for k in range(n_frames):
            frame(k)
            canvas.restore_region(background)  # blit: the background, then only what moves
            for a in moving:
                ax.draw_artist(a)
            writer.grab_frame()
    plt.close(fig)
    return {"frames": n_frames, "seconds": time.perf_counter() - t0, "file": str(out)}


def animate_run(sc, data: dict, out, *, fps: float = 25.0, dpi: int = 80) -> dict:
    """Render a simulated scenario ``sc`` (:class:`mrmjax.Scenario`) from its
    saved samples ``data`` (the ``.npz`` fields: ``t``, ``q``, ``X``, ``X0``)."""
    p = sc.params
    idx = frame_indices(data["t"], fps)
    pts = arm_points(p.robot, data["q"][idx], p.a_k, p.base, p.base_rotation)
    law = p.law.label if p.law.drives else f"{p.law.label} only"
    return render(out, data["t"][idx], data["X"][idx], data["X0"][idx], pts, fps=fps,
                  title=f"{sc.name}: {law}, {p.n_agents} agents", dpi=dpi)
