import jax
import pytest

import mrmjax  # noqa: F401  (enables float64)

jax.config.update("jax_enable_x64", True)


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
