"""How every ``mrmjax`` command fails (docs/scenarios.md, "Errors and exit
status"): one line on stderr starting with ``mrmjax:``, naming the command;
exit status 2 for bad input (a scenario, sweep or tuning file, or a command
line, that cannot be run as written: the project's error types and
argparse's complaints), 1 for a run that failed (anything else); the
traceback only with ``mrmjax --debug``.
"""

from __future__ import annotations

import argparse
import sys
import traceback
from typing import Callable

BAD_INPUT, FAILED, INTERRUPTED = 2, 1, 130


class UsageError(ValueError):
    """A command line that :class:`ArgumentParser` refuses."""


class ArgumentParser(argparse.ArgumentParser):
    """:class:`argparse.ArgumentParser` whose errors raise :class:`UsageError`
    (reported as one line by :func:`run`) instead of printing the usage and
    exiting; ``--help`` still prints and exits 0."""

    def error(self, message: str):
        raise UsageError(f"{message} (see {self.prog} --help)")


def input_errors() -> tuple[type[Exception], ...]:
    """The project's error types for input that cannot be run as written
    (every one a :class:`ValueError`; :class:`~mrmjax._budget.BudgetError` is a
    :class:`~mrmjax.ScenarioError`)."""
    from mrmjax._animate import AnimationError
    from mrmjax.network._graph import GraphError
    from mrmjax.network._leader import LeaderError
    from mrmjax.solvers._sampled import SamplingError
    from mrmjax._config import ScenarioError
    from mrmjax.robots.serial import ModelError

    return (UsageError, ScenarioError, GraphError, LeaderError, SamplingError, ModelError, AnimationError)


def one_line(text: str, limit: int = 2000) -> str:
    """``text`` on one line (whitespace runs collapsed), at most ``limit`` characters."""
    line = " ".join(str(text).split())
    return line if len(line) <= limit else line[:limit - 1] + "…"


def run(command: str, fn: Callable[[], int | None], *, debug: bool = False, stream=None,
        errors: tuple[type[Exception], ...] = ()) -> int:
    """``fn()``'s exit status, or the status of its failure, reported as one
    line ``mrmjax: COMMAND: ...`` on ``stream`` (stderr); with ``debug`` the
    traceback first; ``errors``: the command's own bad-input types beside
    :func:`input_errors` (the tuner's, the sweeps'). A command turns on JAX's 64-bit mode (float64 is the
    default; an application may set what the library, on import, does not)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    stream = sys.stderr if stream is None else stream
    try:
        return int(fn() or 0)
    except KeyboardInterrupt:
        print(f"mrmjax: {command}: interrupted", file=stream)
        return INTERRUPTED
    except Exception as err:  # noqa: BLE001: every failure is reported the same way
        bad_input = isinstance(err, input_errors() + tuple(errors))
        if debug:
            traceback.print_exc(file=stream)
        if bad_input:
            text = one_line(err)
        else:
            first = next((ln for ln in str(err).splitlines() if ln.strip()), "")
            text = one_line(f"failed: {type(err).__name__}: {first}", 500)
            if not debug:
                text += " (mrmjax --debug ... shows the traceback)"
        print(f"mrmjax: {command}: {text}", file=stream)
        return BAD_INPUT if bad_input else FAILED
