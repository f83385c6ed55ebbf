"""A law from a Python file: ``controller = "my_law.py:MyLaw"`` (docs/laws.md).

:func:`load_law` imports the file once per (path, modification time, size),
under a module name of its own (two files of the same name in two folders do
not clash), takes the class, checks it against the protocol of
:class:`~mrmjax.laws.Law` (what can be checked without tracing: its
declarations, that it defines what it must, that it is a frozen dataclass and
builds with no arguments) and returns an instance. Every failure is a
:class:`~mrmjax.laws.LawError` that names the file, the class and how to mend
it, raised before anything compiles. A sweep run over several processes loads
the law in each, by its path (the scenario and sweep readers turn a relative
path into an absolute one).
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import pathlib
import sys
import threading
import traceback

from mrmjax.laws._base import Law, LawError

#: The sensed signals a law may read, and the estimator outputs one may provide or need.
READS = ("q", "qd", "X", "Xd")
OUTPUTS = ("v", "dv")
#: The orders a message may be compared at (0: ``X0``, 1: ``Ẋ0``, 2: ``Ẍ0``).
ORDERS = (0, 1, 2)

_modules: dict = {}  # (path, mtime_ns, size) -> module
_lock = threading.RLock()  # a law file may load another


def is_law_file(controller) -> bool:
    """Whether ``controller`` names a law in a file (``"path.py:Class"``, or a
    bare ``"path.py"``, which :func:`load_law` refuses with the form to use)."""
    return isinstance(controller, str) and (".py:" in controller or controller.endswith(".py"))


def _split(spec: str) -> tuple[str, str]:
    path, sep, cls = spec.rpartition(":")
    if not sep or not path.endswith(".py"):
        raise LawError(f"{spec!r} names no class: write 'path/to/file.py:ClassName' (the path relative to the "
                       "scenario or sweep file, or absolute)")
    if not cls.isidentifier():
        raise LawError(f"{spec!r}: {cls!r} is not a class name; write 'path/to/file.py:ClassName'")
    return path, cls


def absolute(spec: str, base_dir: str | os.PathLike | None = None) -> str:
    """``spec`` with its path made absolute against ``base_dir`` (default: the
    working directory); anything but a law file is returned as it is."""
    if not is_law_file(spec) or ".py:" not in spec:
        return spec
    path, cls = spec.rsplit(":", 1)
    p = pathlib.Path(path).expanduser()
    if not p.is_absolute():
        p = pathlib.Path(base_dir if base_dir is not None else os.getcwd()) / p
    return f"{os.path.normpath(p)}:{cls}"


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return f"{type(err).__name__}: {text[0]}" if text else type(err).__name__


def _module(path: pathlib.Path, spec: str):
    """The module of ``path``, imported once per (path, mtime, size)."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise LawError(f"{spec!r}: no file {str(path)!r} (a relative path is relative to the scenario or sweep "
                       "file that names it)") from None
    if not path.is_file():
        raise LawError(f"{spec!r}: {str(path)!r} is not a file")
    key = (str(path), st.st_mtime_ns, st.st_size)
    with _lock:
        if key in _modules:
            return _modules[key]
        digest = hashlib.sha256(repr(key).encode()).hexdigest()[:16]
        name = f"mrmjax_law_file_{path.stem if path.stem.isidentifier() else 'law'}_{digest}"
        mspec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(mspec)
        sys.modules[name] = module  # dataclasses and pickle look the class's module up by name
        try:
            mspec.loader.exec_module(module)
        except BaseException as err:  # noqa: BLE001 (a SystemExit in the file is a failure to import too)
            del sys.modules[name]
            if isinstance(err, KeyboardInterrupt):
                raise
            line = getattr(err, "lineno", None) if isinstance(err, SyntaxError) else next(
                (f.lineno for f in reversed(traceback.extract_tb(err.__traceback__)) if f.filename == str(path)), None)
            where = f" (line {line})" if line else ""
            raise LawError(f"{spec!r}: importing {str(path)!r} failed{where}: {_first_line(err)}") from None
        _modules[key] = module
        return module


def _strings(value) -> bool:
    return isinstance(value, tuple) and all(isinstance(v, str) and v for v in value)


def check_law_class(cls, where: str) -> None:
    """A :class:`LawError` where ``cls`` does not satisfy the protocol of
    :class:`Law`, as far as it can be checked without tracing it."""
    if not isinstance(cls, type) or not issubclass(cls, Law):
        raise LawError(f"{where} is not a subclass of mrmjax.laws.Law (it is {cls!r}): write "
                       "'class MyLaw(laws.Law)' (docs/laws.md, \"Writing one\")")
    frozen = "__dataclass_params__" in cls.__dict__ and cls.__dataclass_params__.frozen
    if not frozen:
        raise LawError(f"{where} is not a frozen dataclass: decorate it with @dataclasses.dataclass(frozen=True) "
                       "(a law is a static, hashable part of the compiled rollout: its options are fields, "
                       "compared and hashed, and it never changes)")
    fail = lambda msg: LawError(f"{where}: {msg}")
    for attr in ("name", "label"):
        if not (isinstance(getattr(cls, attr), str) and getattr(cls, attr)):
            raise fail(f"{attr} must be a non-empty string, got {getattr(cls, attr)!r}")
    for attr in ("gain_names", "reads", "provides", "needs", "initial", "records", "unchecked"):
        if not _strings(getattr(cls, attr)):
            raise fail(f"{attr} must be a tuple of strings, got {getattr(cls, attr)!r} "
                       "(one name: ('kp',), with the comma)")
    if len(set(cls.gain_names)) != len(cls.gain_names):
        raise fail(f"gain_names lists a gain twice: {cls.gain_names!r}")
    defaults = cls.default_gains
    if not isinstance(defaults, dict):
        raise fail(f"default_gains must be a dict of gain name to number, got {defaults!r}")
    for k, v in defaults.items():
        if k not in cls.gain_names:
            raise fail(f"default_gains names {k!r}, which is not in gain_names {cls.gain_names!r}")
        if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)):
            raise fail(f"default_gains[{k!r}] = {v!r} must be a finite number")
    msgs = cls.messages
    if not isinstance(msgs, dict) or not all(isinstance(k, str) and k for k in msgs):
        raise fail(f"messages must be a dict of message name to order (0, 1 or 2), got {msgs!r}")
    for k, order in msgs.items():
        if isinstance(order, bool) or order not in ORDERS:
            raise fail(f"messages[{k!r}] = {order!r}: the order a message is compared at with the leader must be "
                       "0 (X0), 1 (Ẋ0) or 2 (Ẍ0)")
    for attr, allowed in (("reads", READS), ("provides", OUTPUTS), ("needs", OUTPUTS)):
        bad = [v for v in getattr(cls, attr) if v not in allowed]
        if bad:
            raise fail(f"{attr} has {bad[0]!r}, which is not one of {', '.join(allowed)}")
    for attr in ("informed", "drives", "exact_filters"):
        if not isinstance(getattr(cls, attr), bool):
            raise fail(f"{attr} must be True or False, got {getattr(cls, attr)!r}")
    if cls.needs:
        raise fail(f"it needs the estimator output{'s' * (len(cls.needs) > 1)} {', '.join(map(repr, cls.needs))}, "
                   "and a law from a file runs alone (no estimator feeds it): compute what it needs in the law, "
                   "or compose it in Python, laws.Composite(estimator, MyLaw()), and run it with "
                   "params.replace(law=..., gains=...)")
    if cls.provides and cls.drives:
        raise fail(f"it provides {', '.join(cls.provides)} (an estimator's outputs) and drives (commands a torque); "
                   "an estimator sets drives = False")
    for method in ("init", "rates"):
        if getattr(cls, method) is getattr(Law, method):
            raise fail(f"it defines no {method}(): a law defines init(self, model, gains, given, inputs, shared) "
                       "and rates(self, model, gains, inputs, state, shared) (docs/laws.md)")
    if msgs and cls.message_values is Law.message_values:
        raise fail(f"it broadcasts {', '.join(msgs)} but defines no message_values(self, model, gains, inputs, "
                   "state) returning them")
    if cls.switched is not None:
        if cls.switched not in msgs:
            raise fail(f"switched = {cls.switched!r} is not one of its messages ({', '.join(msgs) or 'none'})")
        for method in ("switching_rates", "sign_coefficient"):
            if getattr(cls, method) is getattr(Law, method):
                raise fail(f"switched = {cls.switched!r} but it defines no {method}() (docs/laws.md, "
                           "\"Located switches\")")


def load_law(spec: str, base_dir: str | os.PathLike | None = None) -> Law:
    """The law a ``"path.py:Class"`` names: the class imported from the file
    (a relative path against ``base_dir``, default the working directory),
    checked against the protocol of :class:`Law`, built with no arguments.
    The file is imported once per (path, modification time); the same file
    gives the same class, so its laws compare equal and a compiled rollout is
    reused. Raises :class:`LawError`."""
    if not isinstance(spec, str):
        raise LawError(f"a law file is named by a string 'path.py:ClassName', got {spec!r}")
    path, name = _split(spec)
    p = pathlib.Path(absolute(f"{path}:{name}", base_dir).rsplit(":", 1)[0])
    module = _module(p, spec)
    where = f"{name} in {str(p)!r}"
    if not hasattr(module, name):
        found = sorted(k for k, v in vars(module).items()
                       if isinstance(v, type) and issubclass(v, Law) and v.__module__ == module.__name__)
        raise LawError(f"{spec!r}: {str(p)!r} has no class {name!r}"
                       + (f"; its laws are {', '.join(found)}" if found else "; it defines no subclass of mrmjax.laws.Law"))
    cls = getattr(module, name)
    check_law_class(cls, where)
    try:
        law = cls()
    except Exception as err:  # noqa: BLE001
        raise LawError(f"{where}: {name}() failed: {_first_line(err)}; a law from a file is built with no "
                       "arguments: give every field a default") from None
    try:
        hash(law)
        same = law == cls()
    except Exception as err:  # noqa: BLE001 (a field that is a list, a dict, an array ...)
        raise LawError(f"{where} is not hashable ({_first_line(err)}): its fields must be hashable values (numbers, "
                       "strings, tuples), not lists, dicts or arrays; a law is a static part of the compiled "
                       "rollout") from None
    if not same:
        raise LawError(f"{where}: two {name}() differ ({name}() == {name}() is False): a law compares equal by its "
                       "fields, so a compiled rollout is reused; do not override __eq__")
    return law
