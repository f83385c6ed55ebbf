"""``mrmjax animate``: the drawn arms against the saved trajectories, the GIF's
frames, a 3-D arm from a DH table, and the errors it names (a handful of frames each)."""

import numpy as np
import pytest
from PIL import Image

from mrmjax import _animate, cli
from mrmjax.robots import from_dh


def test_frame_indices_are_the_samples_nearest_each_frame_time():
    t = np.arange(11) * 0.01  # 100 samples/s over 0.1 s
    np.testing.assert_array_equal(_animate.frame_indices(t, 25.0), [0, 4, 8])
    np.testing.assert_array_equal(_animate.frame_indices(t, 50.0), [0, 2, 4, 6, 8, 10])


def test_animate_run_folder(tiny_run, tmp_path, capsys):
    """The arms' last points are the saved end effectors X (true kinematics plus
    each agent's own base); the GIF has one frame per 1/fps, each different."""
    sc, data = cli.load_run(tiny_run)
    assert sc.name == "tiny" and data["q"].shape == (6, 4, 2)
    pts = _animate.arm_points(sc.params.robot, data["q"], sc.params.a_k, sc.params.base)
    assert pts.shape == (6, 4, 3, 2)
    np.testing.assert_allclose(pts[:, :, -1], data["X"], atol=1e-12)
    np.testing.assert_allclose(pts[:, :, 0], np.broadcast_to(np.asarray(sc.params.base), (6, 4, 2)), atol=0)
    out = tmp_path / "tiny.gif"
    assert cli.main(["animate", str(tiny_run), "--out", str(out), "--fps", "100", "--dpi", "40"]) == 0
    assert "6 frames at 100/s" in capsys.readouterr().out
    with Image.open(out) as im:
        assert im.n_frames == 6 and im.size == (208, 208)
        frames = []
        for k in (0, 5):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB"), dtype=int))
    assert np.abs(frames[0] - frames[1]).sum() > 0


def test_animate_run_folder_as_mp4(tiny_run, tmp_path, capsys):
    """The same run as an MP4 through ffmpeg (the imageio-ffmpeg wheel of the test
    extra where none is on PATH): decoded by ffmpeg again, 6 frames of 208 x 208 at
    100/s, the first and the last different."""
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="pip install imageio-ffmpeg (the test extra has it)")
    out = tmp_path / "tiny.mp4"
    assert cli.main(["animate", str(tiny_run), "--out", str(out), "--fps", "100", "--dpi", "40"]) == 0
    assert "6 frames at 100/s" in capsys.readouterr().out
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    assert tuple(meta["size"]) == (208, 208) and meta["fps"] == 100
    frames = [np.frombuffer(f, np.uint8).astype(int) for f in reader]
    assert len(frames) == 6 and np.abs(frames[0] - frames[-1]).sum() > 0


def test_animate_a_scenario_simulates_it_first(tiny_run, tmp_path, capsys):
    """From a scenario file: simulated (tiny_run's program, already compiled), then drawn."""
    out = tmp_path / "from_toml.gif"
    assert cli.main(["animate", str(tiny_run.parent / "tiny.toml"), "--out", str(out), "--fps", "50", "--dpi", "30"]) == 0
    assert "simulated tiny (0.05 s)" in capsys.readouterr().out
    with Image.open(out) as im:
        assert im.n_frames == 3


def test_spatial_dh_arm_in_3d(tmp_path):
    """A 3-DOF spatial DH arm: its points are drawn on 3-D axes, the GIF written."""
    arm = from_dh([dict(alpha=np.pi / 2, d=0.4, mass=1.0), dict(a=0.5, mass=1.0), dict(a=0.35, mass=1.0)],
                  parameters="full")
    t = np.linspace(0.0, 0.3, 4)
    q = np.stack([np.stack([0.2 * i + t, 0.5 - t, -0.9 + 0.5 * t], -1) for i in range(2)], 1)
    ak = np.tile(np.asarray(arm.nominal_params()[0]), (2, 1))
    pts = _animate.arm_points(arm, q, ak, np.array([[0.0, 0.0, 0.0], [0.8, 0.1, 0.0]]))
    assert pts.shape == (4, 2, 4, 3)
    x0 = np.stack([0.5 + 0.2 * np.cos(t), 0.5 + 0.2 * np.sin(t), 0.5 + 0 * t], -1)
    r = _animate.render(tmp_path / "arm3.gif", t, pts[:, :, -1], x0, pts, fps=10, dpi=40)
    assert r["frames"] == 4
    with Image.open(tmp_path / "arm3.gif") as im:
        assert im.n_frames == 4


def test_errors_are_named_before_simulating(tiny_run, tmp_path, capsys, monkeypatch):
    assert cli.main(["animate", "sim2", "--out", str(tmp_path / "a.avi")]) == 2
    assert "write a .gif" in capsys.readouterr().err
    monkeypatch.setattr(_animate, "ffmpeg", lambda: None)
    assert cli.main(["animate", "sim2", "--out", str(tmp_path / "a.mp4")]) == 2
    assert "MP4 needs ffmpeg" in capsys.readouterr().err
    assert cli.main(["animate", str(tmp_path), "--out", str(tmp_path / "a.gif")]) == 2
    assert "holds no NAME.npz" in capsys.readouterr().err
    with pytest.raises(_animate.AnimationError, match="pick one with --name"):
        (tmp_path / "x.npz").write_bytes((tiny_run / "tiny.npz").read_bytes())
        (tmp_path / "x.scenario.json").write_text((tiny_run / "tiny.scenario.json").read_text())
        (tmp_path / "y.npz").write_bytes((tiny_run / "tiny.npz").read_bytes())
        (tmp_path / "y.scenario.json").write_text((tiny_run / "tiny.scenario.json").read_text())
        cli.load_run(tmp_path)
