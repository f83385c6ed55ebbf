"""The robot descriptions of ``example-robot-data`` (Pinocchio's robot set), found
through the installed package, not a path on one machine.

The PyPI package (``pip install 'mrmjax[robots]'``, or ``example-robot-data``)
ships only data: its ``robots/`` folder (``ur_description/urdf/ur5_robot.urdf``,
``panda_description/urdf/panda.urdf``, ...) lies in the distribution's
``cmeel.prefix/share/example-robot-data/``; a conda or system install puts it in
``<prefix>/share/example-robot-data/``. In a scenario, ``[robot] file =
"robot-data:ur_description/urdf/ur5_robot.urdf"`` names the same file.
"""

from __future__ import annotations

import importlib.metadata
import pathlib
import sys

from mrmjax.robots.serial import ModelError

#: The prefix of a scenario's ``file`` that names a file of example-robot-data.
PREFIX = "robot-data:"
_SHARE = pathlib.Path("share", "example-robot-data", "robots")
_INSTALL = "install it with pip install 'mrmjax[robots]' (or pip install example-robot-data)"


def robot_data_dir() -> pathlib.Path:
    """The ``robots/`` folder of the installed example-robot-data; a
    :class:`ModelError` saying how to install it where it is absent."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        dist = None
    candidates = ([pathlib.Path(dist.locate_file(pathlib.Path("cmeel.prefix") / _SHARE))] if dist else []) + [
        pathlib.Path(sys.prefix) / _SHARE]
    for folder in candidates:
        if folder.is_dir():
            return folder
    if dist is None:
        raise ModelError(f"example-robot-data is not installed; {_INSTALL}")
    raise ModelError(f"example-robot-data {dist.version} is installed but its robots/ folder is not at "
                     f"{candidates[0]}; reinstall it ({_INSTALL})")


def robot_data_file(relative: str) -> pathlib.Path:
    """The file ``relative`` to example-robot-data's ``robots/`` folder, e.g.
    ``robot_data_file("ur_description/urdf/ur5_robot.urdf")``; a
    :class:`ModelError` naming what the folder holds where it is not there."""
    root = robot_data_dir()
    rel = pathlib.PurePosixPath(relative)
    if rel.is_absolute() or ".." in rel.parts or not rel.parts:
        raise ModelError(f"robot-data file {relative!r}: give a path inside example-robot-data's robots/ folder, "
                         "e.g. 'ur_description/urdf/ur5_robot.urdf'")
    path = root.joinpath(*rel.parts)
    if path.is_file():
        return path
    top = root / rel.parts[0]
    if not top.is_dir():
        names = sorted(p.name for p in root.iterdir() if p.is_dir())
        raise ModelError(f"robot-data file {relative!r}: example-robot-data has no {rel.parts[0]!r}; its robots are "
                         f"{', '.join(names)}")
    files = sorted(str(p.relative_to(root)) for p in top.rglob("*") if p.suffix in (".urdf", ".xml", ".sdf"))
    raise ModelError(f"robot-data file {relative!r} is not in example-robot-data; {rel.parts[0]} has "
                     f"{', '.join(files) or 'no robot description'}")


def resolve(file: str) -> pathlib.Path:
    """A robot file name as a scenario gives it: ``robot-data:RELATIVE`` is
    :func:`robot_data_file`'s, anything else a path."""
    return robot_data_file(file[len(PREFIX):]) if file.startswith(PREFIX) else pathlib.Path(file)
