"""The command line: check, simulate (formats of .npz and metrics.json)."""

import json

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


def test_simulate_writes_formats(tiny_run):
    """The session's tiny run (conftest.py: Simulation 2 over 0.05 s, distinct bases)."""
    data = np.load(tiny_run / "tiny.npz")
    T = 6
    shapes = {"t": (T,), "X0": (T, 2), "Xd0": (T, 2), "X": (T, 4, 2), "q": (T, 4, 2), "qd": (T, 4, 2),
              "tau": (T, 4, 2), "vhat": (T, 4, 2), "ahat_d": (T, 4, 3), "ahat_k": (T, 4, 2)}
    for k, s in shapes.items():
        assert data[k].shape == s, k
    np.testing.assert_allclose(data["t"], np.arange(T) * 0.01)
    m = json.loads((tiny_run / "metrics.json").read_text())["tiny"]
    for k in ("observer_error", "tracking_error"):
        assert set(m[k]) == {"2", "5", "10", "20", "end"}
        assert m[k]["2"] is None and m[k]["end"] is not None
    for k in ("settle_time_1e-2", "peak_torque", "min_det_jhat", "damping_active", "nonfinite", "horizon"):
        assert k in m
    assert m["damping_active"] is True and m["min_det_jhat"] < 1e-12 and m["peak_torque"] > 1e4
    cfg = json.loads((tiny_run / "tiny.scenario.json").read_text())
    assert cfg["name"] == "tiny" and cfg["horizon"] == 0.05 and cfg["robot"]["base"][1] == [0.3, -0.2]
    assert cfg["gains"]["alpha"] == 20.0 and cfg["integrator"] == {"method": "adaptive"}  # sim2's and the defaults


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
    assert "[FAIL] graph: undirected; Lemma 2" in capsys.readouterr().out


def test_check_spatial3_and_its_arms(capsys):
    """The embedded spatial3: ``mrmjax check`` gives the tilted circle's
    c1 = c2 = r ω² √(ω² + (k1+1)²) = 0.1 √10; the arms' X(0) (= z(0)) against
    the wrist centre by the PUMA 560's standard DH matrices multiplied here;
    the estimates at the stated relative errors."""
    import mrmjax

    assert cli.main(["check", "spatial3"]) == 0
    out = capsys.readouterr().out
    assert f"c1 = sup‖φ_d‖ = {0.1 * np.sqrt(10):.6g}" in out and "leader Circle in 3-D" in out
    sc = mrmjax.load_scenario("spatial3")
    p = sc.params

    def dh(theta, d, a, alpha):
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        return np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]])

    for i, q in enumerate(np.asarray(sc.state0.q)):
        t = dh(q[0], 0, 0, np.pi / 2) @ dh(q[1], 0, 0.4318, 0) @ dh(q[2], 0.15005, 0.0203, -np.pi / 2)
        np.testing.assert_allclose(mrmjax.measure(p, sc.state0)[0][i], (t @ [0, 0, 0.4318, 1])[:3], atol=1e-14)
    assert p.robot.n_x == 3 and p.robot.n_d == 15 and p.robot.gravity == (0.0, 0.0, -9.81)
    np.testing.assert_allclose(p.a_k[0], [0.4318, 0.0203, 0.15005, 0.4318])
    np.testing.assert_allclose(sc.state0.ahat_k, p.a_k * (1 + np.array([0.10, -0.10, 0.15, -0.05]))[:, None])
    np.testing.assert_allclose(sc.state0.ahat_d, p.a_d * (1 + np.array([0.30, -0.20, 0.25, -0.30]))[:, None])



def test_check_directed_graph_says_no_guarantee(tmp_path, capsys):
    """A directed cycle 1 → 2 → 3 → 4 → 1 with the leader at agent 1: min Re λ(H)
    is the smallest real part of 1 + μ, (μ − 1) μ³ = 1 (test_graph's closed form)."""
    f = tmp_path / "directed.toml"
    f.write_text('extends = "sim2"\n[graph]\ndirected = true\nedges = [[2, 1], [3, 2], [4, 3], [1, 4]]\n'
                 'leader_access = [1]\n')
    assert cli.main(["check", str(f)]) == 1
    out = capsys.readouterr().out
    mre = (np.roots([1.0, -1.0, 0.0, 0.0, -1.0]) + 1).real.min()
    assert "[n/a] graph: directed, every agent reached" in out and f"min Re λ(H) = {mre:.6g}" in out
    assert "no guarantee" in out and "Lemma 2: H" not in out


# -- how every command fails --------------------------------------------------------------
def _one_line(err: str, command: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"mrmjax: {command}: "), err
    return lines[0]


def test_bad_input_is_one_line_and_status_2(tmp_path, capsys):
    big = tmp_path / "big.toml"
    big.write_text('extends = "sim2"\nhorizon = 1e9\n')
    assert cli.main(["simulate", str(big), "--out", str(tmp_path / "o")]) == 2
    assert "memory budget" in _one_line(capsys.readouterr().err, "simulate")
    assert cli.main(["simulate", "sim2", "--out", str(tmp_path / "o"), "--memory-budget", "1KB"]) == 2
    assert "above the memory budget of 1000 B (--memory-budget" in _one_line(capsys.readouterr().err, "simulate")
    assert cli.main(["check", "sim2", "--memory-budget", "lots"]) == 2
    assert "memory budget = 'lots' is not a memory size" in _one_line(capsys.readouterr().err, "check")
    assert cli.main(["simulate", "sim2"]) == 2  # argparse's complaint, one line too
    assert "the following arguments are required: --out" in _one_line(capsys.readouterr().err, "simulate")
    assert cli.main(["--debug", "tune", str(big), "--out", str(tmp_path / "t")]) == 2
    assert "unknown key 'extends'" in capsys.readouterr().err  # with --debug, the traceback first
    assert cli.main(["tune", str(big), "--out", str(tmp_path / "t")]) == 2
    _one_line(capsys.readouterr().err, "tune")
    assert cli.main(["sweep", str(big), "--out", str(tmp_path / "s"), "--memory-budget", "1GB"]) == 2
    assert "unknown key 'extends'" in _one_line(capsys.readouterr().err, "sweep")
    assert cli.main(["report", str(tmp_path / "nothing")]) == 2
    assert "holds no sweep" in _one_line(capsys.readouterr().err, "report")
    assert not (tmp_path / "o").exists() and not (tmp_path / "s").exists()


def test_a_failed_run_is_one_line_and_status_1_with_the_traceback_on_debug(tmp_path, capsys, monkeypatch):
    def boom(sc):
        raise RuntimeError("RESOURCE_EXHAUSTED: Out of memory\nwhile running")

    monkeypatch.setattr(cli, "simulate_scenario", boom)
    argv = ["simulate", "sim2", "--out", str(tmp_path), "--horizon", "0.05"]
    assert cli.main(argv) == 1
    line = _one_line(capsys.readouterr().err, "simulate")
    assert line == ("mrmjax: simulate: failed: RuntimeError: RESOURCE_EXHAUSTED: Out of memory "
                    "(mrmjax --debug ... shows the traceback)")
    assert cli.main(["--debug"] + argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("Traceback") and "in boom" in err
    assert err.strip().splitlines()[-1] == "mrmjax: simulate: failed: RuntimeError: RESOURCE_EXHAUSTED: Out of memory"


# -- the apps' layering (source only: nothing compiles) --------------------------------------------
_PACKAGE = __import__("pathlib").Path(__file__).resolve().parents[1] / "mrmjax"
#: The apps: they reach the core (network, solvers, laws, robots) through public names only.
_APPS = ["tune.py", "cli.py", "_report_html.py", "_animate.py", "_plots.py",
         *(f"sweep/{p.name}" for p in sorted((_PACKAGE / "sweep").glob("*.py")))]
#: The apps' own helpers, which they may import by their private names.
_APP_HELPERS = ("mrmjax._budget", "mrmjax._exit", "mrmjax._config", "mrmjax._report_html", "mrmjax._animate",
                "mrmjax._plots", "mrmjax.sweep.")


def _private(name: str) -> bool:
    return any(part.startswith("_") for part in name.split(".")) and not name.startswith(_APP_HELPERS)


def test_apps_import_no_private_core_module():
    """Every ``import``/``from ... import`` in the apps (module level or inside
    a function), and every ``mrmjax._x`` attribute they read, names a public
    module of mrmjax or one of the apps' own helpers."""
    import ast

    found = []
    for rel in _APPS:
        tree = ast.parse((_PACKAGE / rel).read_text(), rel)
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module.split(".")[0] == "mrmjax":
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names if a.name.startswith("_")]
            elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "mrmjax":
                names = [f"mrmjax.{node.attr}"]
            found += [f"{rel}:{node.lineno}: {n}" for n in names if n.split(".")[0] == "mrmjax" and _private(n)]
    assert not found, "apps reach private core modules:\n" + "\n".join(found)


def test_no_module_outside_laws_names_a_law():
    """Outside ``mrmjax/laws/`` no string in the code (docstrings aside) names
    a registered controller: defaults come from
    :data:`mrmjax.laws.DEFAULT_CONTROLLER`, messages from the registry."""
    import ast
    import re

    from mrmjax.laws import CONTROLLERS, OBSERVERS

    # "observer" is also the [observer] table's name
    named = re.compile(r"\b(" + "|".join(map(re.escape, set(CONTROLLERS) - set(OBSERVERS))) + r")\b")
    found = []
    for path in sorted(_PACKAGE.rglob("*.py")):
        if "laws" in path.relative_to(_PACKAGE).parts[:1]:
            continue
        tree = ast.parse(path.read_text(), str(path))
        docs = {id(n.body[0].value) for n in ast.walk(tree)
                if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and n.body
                and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
        found += [f"{path.relative_to(_PACKAGE)}:{n.lineno}: {n.value!r}" for n in ast.walk(tree)
                  if isinstance(n, ast.Constant) and isinstance(n.value, str) and id(n) not in docs
                  and named.search(n.value)]
    assert not found, "modules outside mrmjax/laws/ name a law:\n" + "\n".join(found)
