"""Robot models. Each is a module with one frozen dataclass implementing
:class:`mrmjax.robots.Robot`; :func:`get` looks one up by its scenario name."""

from mrmjax.robots._base import Robot
from mrmjax.robots.planar2 import PlanarTwoLink

MODELS = {"planar2": PlanarTwoLink}


def get(name: str, **options) -> Robot:
    """The robot model registered under ``name`` (scenario key ``robot.model``)."""
    if name not in MODELS:
        raise ValueError(f"robot.model = {name!r} is unknown; choose one of {sorted(MODELS)}")
    return MODELS[name](**options)


__all__ = ["Robot", "PlanarTwoLink", "MODELS", "get"]
