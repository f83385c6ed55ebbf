"""The command line: check, simulate (formats of .npz and metrics.json), tune
end to end."""

import json
import pathlib
import shutil

import numpy as np

from mrmjax import cli


def test_check_paper_scenario(capsys):
    assert cli.main(["check", "sim2"]) == 0
    out = capsys.readouterr().out
    assert "λmin(H) = 0.381966" in out and "c1 + c2 = 3.16228" in out and "4 k2 λmin(H) = 12.2229" in out


def test_check_failing_conditions(tmp_path, capsys):
    f = tmp_path / "weak.toml"
    f.write_text('extends = "sim2"\n[gains]\nk3 = 1.0\nk1 = 20.0\n')
    assert cli.main(["check", str(f)]) == 1
    out = capsys.readouterr().out
    assert out.count("[FAIL]") == 2 and "raise gains.k3 above" in out and "lower gains.k1" in out


def test_bad_scenario_message(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text('extends = "sim2"\n[gains]\nalpha = -3.0\n')
    assert cli.main(["simulate", str(f), "--out", str(tmp_path)]) == 2
    assert "gains.alpha" in capsys.readouterr().err


def test_simulate_writes_formats(tmp_path):
    f = tmp_path / "short.toml"
    f.write_text('extends = "sim2"\nname = "short"\nhorizon = 0.05\n')
    assert cli.main(["simulate", str(f), "--out", str(tmp_path), "--no-figures"]) == 0
    data = np.load(tmp_path / "short.npz")
    T = 6
    shapes = {"t": (T,), "X0": (T, 2), "Xd0": (T, 2), "X": (T, 4, 2), "q": (T, 4, 2), "qd": (T, 4, 2),
              "tau": (T, 4, 2), "vhat": (T, 4, 2), "ahat_d": (T, 4, 3), "ahat_k": (T, 4, 2)}
    for k, s in shapes.items():
        assert data[k].shape == s, k
    np.testing.assert_allclose(data["t"], np.arange(T) * 0.01)
    m = json.loads((tmp_path / "metrics.json").read_text())["short"]
    for k in ("observer_error", "tracking_error"):
        assert set(m[k]) == {"2", "5", "10", "20", "end"}
        assert m[k]["2"] is None and m[k]["end"] is not None
    for k in ("settle_time_1e-2", "peak_torque", "min_det_jhat", "damping_active", "nonfinite", "horizon"):
        assert k in m
    assert m["damping_active"] is True and m["min_det_jhat"] < 1e-12 and m["peak_torque"] > 1e4


def test_nonfinite_run_is_reported_not_raised(tmp_path, capsys):
    """A run that blows up (RK4 at 1e-3 through the stiff start) still writes its
    files, with nonfinite: true."""
    f = tmp_path / "blowup.toml"
    f.write_text('extends = "sim2"\nname = "blowup"\nhorizon = 0.05\n[integrator]\nmethod = "rk4"\ndt = 1e-3\n')
    assert cli.main(["simulate", str(f), "--out", str(tmp_path), "--no-figures"]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())["blowup"]
    assert m["nonfinite"] is True and "error at end nan" in capsys.readouterr().out


def test_check_reports_lemma2_failure(tmp_path, capsys):
    f = tmp_path / "noleader.toml"
    f.write_text('extends = "sim2"\n[graph]\nleader_access = []\n')
    assert cli.main(["check", str(f)]) == 1
    assert "[FAIL] Lemma 2" in capsys.readouterr().out


def test_tune_end_to_end_and_its_tuned_toml_from_another_directory(tmp_path, monkeypatch, capsys):
    """``mrmjax tune`` on a file whose base scenario is a relative path: it
    writes evaluation.json, the figures and a tuned.toml that ``mrmjax
    simulate`` loads from another working directory, with the tuned gains."""
    (tmp_path / "scen").mkdir()
    (tmp_path / "cfg").mkdir()
    shutil.copy(pathlib.Path(__file__).parent / "data" / "gentle_sim2.toml", tmp_path / "scen" / "base.toml")
    # The configuration of tests/test_tune.py's gentle_cfg("sim2") (its gradient
    # program is compiled once for both), with a short held-out evaluation.
    (tmp_path / "cfg" / "t.toml").write_text(
        'scenario = "../scen/base.toml"\nhorizon = 0.3\nsave_every = 0.01\n'
        'tune = ["k1", "k2", "k3", "k4", "alpha", "gamma1", "gamma2"]\n'
        '[integrator]\ndt = 1e-3\nschedule = []\n'
        '[objective]\nise = 1.0\neffort = 1e-4\nterminal = 1.0\nitse = 1.0\nlemma3 = 1.0\n'
        'torque_excess = 1.0\ntorque_limit = 100.0\n'
        '[optimizer]\nsteps = 2\nbatch = 2\nlearning_rate = 0.1\n'
        '[evaluation]\nn = 2\nhorizon = 0.1\n')
    monkeypatch.chdir(tmp_path)
    assert cli.main(["tune", "cfg/t.toml", "--out", "runs/t"]) == 0
    out = tmp_path / "runs" / "t"
    ev = json.loads((out / "evaluation.json").read_text())
    for who in ("paper", "tuned"):
        assert ev[who]["n"] == 2 and ev[who]["nonfinite_fraction"] == 0.0 and ev[who]["ise_mean"] > 0
    assert ev["paper_gains"] == {"k1": 2.0, "k2": 8.0, "k3": 5.0, "k4": 5.0, "alpha": 20.0, "gamma1": 3.0, "gamma2": 0.05}
    assert ev["tuned_gains"] != ev["paper_gains"]
    assert all((out / f).stat().st_size > 0 for f in ev["figures"])
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")
    # 0.05 s, as test_simulate_writes_formats: the same compiled program.
    assert cli.main(["simulate", str(out / "tuned.toml"), "--out", "sim", "--horizon", "0.05", "--no-figures"]) == 0
    from mrmjax import load_scenario

    sc = load_scenario(str(out / "tuned.toml"))
    for k, v in ev["tuned_gains"].items():
        assert float(getattr(sc.params.gains, k)) == v
    np.testing.assert_allclose(sc.state0.q[1], [0.0108, 1.0363])  # the base scenario's gentle start
    assert json.loads((tmp_path / "elsewhere" / "sim" / "metrics.json").read_text())
