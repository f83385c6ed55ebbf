"""The on-disk store: ``.npz`` chunks plus ``manifest.json``, all written atomically.

A chunk is written to a temporary file in the same directory, flushed and
``fsync``-ed, then renamed over its final name (``os.replace``); the manifest
is rewritten the same way after each chunk and lists every complete chunk with
its SHA-256. Only a chunk the manifest lists, whose bytes match, counts as
complete: a file a crash left behind (temporary or unlisted) is never read.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pathlib

import numpy as np

from mrmjax.sweep._config import SweepError, SweepSpec

FORMAT = "mrmjax-sweep/1"
MANIFEST = "manifest.json"
CHUNK_DIR = "chunks"
_TMP = ".tmp-"


def atomic_write_bytes(path: pathlib.Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that ``path`` is either absent, the old
    content, or all of ``data``, whatever the moment the process dies."""
    path = pathlib.Path(path)
    tmp = path.with_name(f"{_TMP}{path.name}.{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def new_manifest(spec: SweepSpec, plan: list[dict]) -> dict:
    return {"format": FORMAT, "digest": spec.digest, "config": spec.config, "n_scenarios": spec.n_scenarios,
            "plan": plan, "chunks": {}}


def read_manifest(out: pathlib.Path) -> dict | None:
    p = pathlib.Path(out) / MANIFEST
    if not p.is_file():
        return None
    m = json.loads(p.read_text())
    if m.get("format") != FORMAT:
        raise SweepError(f"{p}: not a mrmjax sweep manifest (format {m.get('format')!r}, expected {FORMAT!r})")
    return m


def write_manifest(out: pathlib.Path, manifest: dict) -> None:
    atomic_write_bytes(pathlib.Path(out) / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True).encode())


def write_chunk(out: pathlib.Path, manifest: dict, name: str, arrays: dict, info: dict) -> None:
    """Write one chunk atomically, then record it (with its hash) in the manifest."""
    data = _npz_bytes(arrays)
    rel = f"{CHUNK_DIR}/{name}.npz"
    atomic_write_bytes(pathlib.Path(out) / rel, data)
    manifest["chunks"][name] = dict(info, file=rel, sha256=sha256(data))
    write_manifest(out, manifest)


def chunk_complete(out: pathlib.Path, manifest: dict, name: str) -> bool:
    """Whether the manifest lists ``name`` and its file holds exactly those bytes."""
    entry = manifest["chunks"].get(name)
    if entry is None:
        return False
    p = pathlib.Path(out) / entry["file"]
    return p.is_file() and sha256(p.read_bytes()) == entry["sha256"]


def remove_partials(out: pathlib.Path) -> list[pathlib.Path]:
    """Delete temporary files an interrupted run left behind; returns them."""
    gone = []
    for d in (pathlib.Path(out), pathlib.Path(out) / CHUNK_DIR):
        if d.is_dir():
            for p in d.glob(f"{_TMP}*"):
                p.unlink()
                gone.append(p)
    return gone


def load_chunks(out: pathlib.Path) -> list[tuple[dict, dict]]:
    """Every complete chunk, in plan order, as ``(manifest entry, arrays)``."""
    out = pathlib.Path(out)
    m = read_manifest(out)
    if m is None:
        raise SweepError(f"{out} holds no sweep ({MANIFEST} is missing); run `mrmjax sweep FILE --out {out}` first")
    chunks = []
    for step in m["plan"]:
        name = step["name"]
        if not chunk_complete(out, m, name):
            continue
        with np.load(out / m["chunks"][name]["file"]) as z:
            chunks.append((m["chunks"][name], {k: z[k] for k in z.files}))
    return chunks


def load_columns(out: pathlib.Path) -> dict[str, np.ndarray]:
    """The per-scenario scalar columns of every complete chunk, concatenated
    (per-agent arrays stay in the chunk files: their width depends on N)."""
    chunks = load_chunks(out)
    if not chunks:
        return {}
    keys = [k for k, v in chunks[0][1].items() if v.ndim == 1 and not k.startswith("traj_")]
    return {k: np.concatenate([c[k] for _, c in chunks]) for k in keys}


def load_trajectories(out: pathlib.Path) -> dict[int, dict[str, np.ndarray]]:
    """The decimated trajectories a sweep recorded (``trajectories.indices``):
    ``{scenario index: {"t": ..., "X": ..., "X0": ..., "tau": ..., ...}}``."""
    found = {}
    for _, c in load_chunks(out):
        if "traj_index" not in c:
            continue
        fields = [k for k in c if k.startswith("traj_") and k != "traj_index"]
        for row, i in enumerate(c["traj_index"]):
            found[int(i)] = {k[len("traj_"):]: c[k][row] for k in fields}
    return found
