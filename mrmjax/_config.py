"""Checking and merging the TOML tables of scenario, sweep and tuning files.

A schema maps each key to a nested schema (a table) or to a kind name; every
kind is a predicate and the words an error uses for it. Checks run eagerly and
raise the caller's error class, naming the key.
"""

from __future__ import annotations

import copy
import math
from typing import Callable


class ScenarioError(ValueError):
    """A scenario file or dict that cannot be simulated as written."""


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


NUM, INT, STR, BOOL, LIST, ANY = "number", "integer", "string", "boolean", "array", "any"
RANGE, INTS = "range", "ints"
#: A table of named numbers whose names another check knows (a law's gains).
NUMBERS = "numbers"
#: A table of named ranges (each a number or ``[low, high]``) whose names another check knows (a law's gains).
RANGES = "ranges"

KINDS: dict[str, tuple[Callable, str]] = {
    NUM: (is_number, "a number"),
    INT: (is_int, "an integer"),
    STR: (lambda v: isinstance(v, str), "a string"),
    BOOL: (lambda v: isinstance(v, bool), "a boolean"),
    LIST: (lambda v: isinstance(v, list), "an array"),
    ANY: (lambda v: True, "anything"),
    RANGE: (lambda v: is_number(v) or (isinstance(v, list) and len(v) == 2 and all(map(is_number, v))),
            "a number (fixed) or [low, high] (drawn uniformly)"),
    INTS: (lambda v: is_int(v) or (isinstance(v, list) and len(v) > 0 and all(map(is_int, v))),
           "an integer or a list of integers"),
    NUMBERS: (lambda v: isinstance(v, dict) and all(map(is_number, v.values())), "a table of numbers (name = value)"),
}


def _numbers(v):
    if isinstance(v, dict):
        v = list(v.values())
    if isinstance(v, list):
        for x in v:
            yield from _numbers(x)
    elif is_number(v):
        yield v


def _finite(x) -> bool:
    """A float that is not NaN or inf, or an int (of any size: TOML's may exceed a float's range)."""
    return isinstance(x, int) or math.isfinite(x)


def check_keys(cfg: dict, schema: dict, error: type[Exception], prefix: str = "") -> None:
    """Raise ``error`` for an unknown key, a value of the wrong kind, or a
    non-finite number anywhere in a value."""
    for key, value in cfg.items():
        path = f"{prefix}{key}"
        if key not in schema:
            raise error(f"unknown key {path!r}; known keys here: {', '.join(sorted(schema))}")
        kind = schema[key]
        if isinstance(kind, dict):
            if not isinstance(value, dict):
                raise error(f"{path!r} must be a table ([{path}]), got {type(value).__name__}")
            check_keys(value, kind, error, path + ".")
            continue
        if kind in (NUMBERS, RANGES):  # each entry its own number (or range), named in errors
            entry = NUM if kind == NUMBERS else RANGE
            if not isinstance(value, dict):
                raise error(f"{path!r} must be a table ([{path}]) of numbers, got {type(value).__name__}")
            for k, v in value.items():
                ok, want = KINDS[entry]
                if not ok(v):
                    raise error(f"'{path}.{k}' must be {want}, got {v!r}")
                if any(not _finite(x) for x in _numbers(v)):
                    raise error(f"'{path}.{k}' = {v} is not finite (NaN or inf); give a finite number")
            continue
        ok, want = KINDS[kind]
        if not ok(value):
            raise error(f"{path!r} must be {want}, got {value!r}")
        if any(not _finite(x) for x in _numbers(value)):
            raise error(f"{path!r} = {value} is not finite (NaN or inf); give finite numbers")


def merge(base: dict, over: dict) -> dict:
    """``over`` laid over ``base``, tables merged key by key."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        out[k] = merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def require_x64(dtype, error: type[Exception], where: str) -> None:
    """``error`` where ``dtype`` is float64 and JAX's 64-bit mode is off (JAX
    would silently give float32): the message says how to turn it on."""
    import jax
    import numpy as np

    if np.dtype(dtype) == np.float64 and not jax.config.jax_enable_x64:
        raise error(f"{where}: float64 needs JAX's 64-bit mode, which is off (importing mrmjax changes no JAX "
                    "setting): call jax.config.update('jax_enable_x64', True) at the start of the program (or set "
                    "JAX_ENABLE_X64=1), or ask for float32 (dtype=jnp.float32)")
