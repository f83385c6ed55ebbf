"""Suite-wide set-up: float64, a persistent compilation cache inside the
checkout (``.jax_cache/``, ignored by git), and XLA's cheapest compilation.
The suite's cost is almost all XLA compilation; with the cache, a program
compiled once (in either pytest-xdist worker, in a test's subprocess, or in
another test that builds the same program) is loaded instead of compiled
again, and a second run starts warm. A fresh clone starts cold and passes all
the same (docs/testing.md).

The tests check the mathematics, not the compiler's optimisations, so they
compile with most of XLA's optimisations off (``jax_disable_most_optimizations``:
LLVM at level 0, no expensive LLVM passes) and with XLA's legacy CPU fusion
emitters: measured on this machine, a quarter less CPU for the heavy modules
with the same results to round-off (``mrmjax reproduce``'s pinned figures
to 3e-8). ``MRMJAX_TEST_XLA_DEFAULTS=1`` runs the whole suite with XLA's
defaults.
Set in the environment too, so that the tests' subprocesses inherit them.
"""

import gc
import os
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
#: XLA's settings for the suite (module docstring); ``MRMJAX_TEST_XLA_DEFAULTS=1``: none.
CHEAP_XLA = os.environ.get("MRMJAX_TEST_XLA_DEFAULTS", "0") != "1"
if CHEAP_XLA:
    if "xla_cpu_use_fusion_emitters" not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_fusion_emitters=false").strip()
    os.environ.setdefault("JAX_DISABLE_MOST_OPTIMIZATIONS", "1")
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(ROOT / ".jax_cache"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

import jax  # noqa: E402
import pytest  # noqa: E402

import mrmjax  # noqa: E402,F401  (enables float64)

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
# Python's cyclic garbage collector, rarely: its full collections walk every
# live object (JAX's caches, the traced programs) and cost about a sixth of
# tracing and lowering (tests/test_tune.py's (43) gradient: 8.4-8.8 s of
# tracing with the defaults, 7.0-7.3 s without them; 13 full collections
# found 32-54 objects to free, the peak memory the same). The imports' objects
# are frozen out of it for good. ``MRMJAX_TEST_GC_DEFAULTS=1``: Python's defaults.
if os.environ.get("MRMJAX_TEST_GC_DEFAULTS", "0") != "1":
    gc.freeze()
    gc.set_threshold(100_000, 50, 100)
jax.config.update("jax_persistent_cache_min_compile_time_secs", float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))
jax.config.update("jax_persistent_cache_min_entry_size_bytes", int(os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"]))


#: Modules in the order the two workers should take them (``make test`` runs
#: pytest-xdist with ``--dist loadscope --no-loadscope-reorder``: a module's
#: tests, and so its module-scoped fixtures, stay on one worker, and the
#: modules go out in this order, not by test count): the longest first (wall
#: seconds measured with a per-test listener), so that neither worker is left
#: with a long module at the end.
LONGEST_FIRST = ("test_tune.py", "test_switches.py", "test_paper.py", "test_sweep.py", "test_integrate.py",
                 "test_serial.py", "test_sweep_multiprocess.py", "test_closed_form.py", "test_sampled.py",
                 "test_rollout.py", "test_controller.py", "test_checkpoint.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


@pytest.fixture(scope="session")
def sim2():
    return mrmjax.load_scenario("sim2")


@pytest.fixture(scope="session")
def sim3():
    return mrmjax.load_scenario("sim3")


@pytest.fixture(scope="session")
def smooth_sim2():
    """Simulation 2 with agent 4 moved off the singularity: no damping, so the
    closed forms of the paper hold exactly."""
    q = [[-0.785398, 0.785398], [0.0, 1.570796], [0.785398, -0.785398], [0.785398, 1.2]]
    return mrmjax.load_scenario("sim2", overrides={"initial": {"q": q}})


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory):
    """A ``mrmjax simulate`` folder of Simulation 2 over 0.05 s with figures and
    distinct arm bases, shared by the format, animation and page tests (the
    same program as test_cli's and test_tune's other 0.05 s runs)."""
    from mrmjax import cli

    root = tmp_path_factory.mktemp("tiny_run")
    (root / "tiny.toml").write_text('extends = "sim2"\nname = "tiny"\nhorizon = 0.05\n[robot]\nbase = [[0.0, 0.0], '
                                    '[0.3, -0.2], [-0.25, 0.15], [0.1, 0.4]]\n')
    assert cli.main(["simulate", str(root / "tiny.toml"), "--out", str(root / "run")]) == 0
    return root / "run"
