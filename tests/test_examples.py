"""Every script in examples/ runs, on a tiny horizon and size, in this process
(so that the programs the rest of the suite compiles are found in memory or in
the compilation cache): what each writes is checked, so that none goes stale."""

import json
import pathlib
import runpy
import sys

import numpy as np
import pytest

import mrmjax

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

#: script, its arguments (tiny: the programs conftest's 0.05 s run and test_sweep's tiny
#: sweep compile), what it must write under --out.
CASES = {
    "reproduce": (["--horizon", "0.05", "sim2"], ["index.html", "sim2.gif", "sim2.npz", "fig08_sim2_paths.png"]),
    "custom_graph": (["--horizon", "0.05"], ["index.html", "custom_graph.gif", "custom_graph.scenario.json"]),
    "sweep": (["--n-scenarios", "4", "--horizon", "0.2"], ["index.html", "summary.json", "plots/by_family.png"]),
    # Fixed RK4 steps: the URDF arm's adaptive rollout compiles for minutes, this one in ~15 s of CPU.
    "urdf_robot": (["--horizon", "0.01", "--rk4", "2.5e-5"], ["index.html", "urdf_robot.gif", "urdf_robot.npz"]),
}


#: Examples another test runs (its checks go further): test_tune.py's end-to-end test runs tune.py,
#: test_law_file.py runs my_law.py (the law examples/my_law.toml loads from a file) on its own program.
ELSEWHERE = {"tune": "tests/test_tune.py::test_tune_end_to_end_and_its_tuned_toml_from_another_directory",
             "my_law": "tests/test_law_file.py::test_the_example_law_runs_continuous_and_as_a_script"}


def test_every_example_is_run():
    assert sorted(p.stem for p in (ROOT / "examples").glob("*.py")) == sorted(CASES | ELSEWHERE)
    for name, test in ELSEWHERE.items():
        path, func = test.split("::")
        text = (ROOT / path).read_text()
        assert f'"examples" / "{name}.py"' in text and f"def {func}(" in text


@pytest.mark.parametrize("name", sorted(CASES))
def test_example_runs(name, tmp_path, monkeypatch, capsys):
    args, files = CASES[name]
    monkeypatch.setattr(sys, "argv", [f"examples/{name}.py", *args, "--out", str(tmp_path / "out")])
    runpy.run_path(str(ROOT / "examples" / f"{name}.py"), run_name="__main__")
    out = capsys.readouterr().out
    for f in files:
        assert (tmp_path / "out" / f).stat().st_size > 0, f
    if name == "custom_graph":
        cfg = json.loads((tmp_path / "out" / "custom_graph.scenario.json").read_text())
        assert cfg["graph"]["edges"] == [[1, 2], [2, 3], [3, 4]] and "[ok] graph: undirected; Lemma 2" in out
    if name == "urdf_robot":
        assert "a_d: 4 base parameters of 20" in out and "[ok] graph: Lemma 3: k1 < 4 k2" in out
        with np.load(tmp_path / "out" / "urdf_robot.npz") as run:
            assert run["t"][-1] == pytest.approx(0.01) and np.all(np.isfinite(run["q"]))
            assert np.max(np.abs(run["q"][-1] - run["q"][0])) > 1e-4  # the arms moved


def test_readme_urdf_team_scenario():
    """The README's URDF team (examples/urdf_team.toml) loads from another
    directory: the URDF's arm for every agent, estimates 20 % off its true
    parameters (against the robot read from the file directly)."""
    sc = mrmjax.load_scenario(str(EXAMPLES / "urdf_team.toml"))
    arm = mrmjax.robots.from_urdf(EXAMPLES / "arm2r.urdf", "base", "hand")
    a_k, a_d = (np.asarray(x) for x in arm.nominal_params())
    np.testing.assert_allclose(sc.params.a_k, np.broadcast_to(a_k, sc.params.a_k.shape), rtol=1e-15)
    np.testing.assert_allclose(sc.state0.ahat_k, np.broadcast_to(0.8 * a_k, sc.state0.ahat_k.shape), rtol=1e-14)
    np.testing.assert_allclose(sc.state0.ahat_d, np.broadcast_to(1.2 * a_d, sc.state0.ahat_d.shape), rtol=1e-14)
