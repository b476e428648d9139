"""Atomic, checksummed checkpoints of pytrees (parameters, optimizer state, PRNG keys).

A run keeps its checkpoints in `run_dir/checkpoints/`: one `<name>.ckpt` file per save and a
text file `latest` naming the newest one. Every file is written to a temp file in the same
directory, fsynced, and moved into place with `os.replace`, so a crash at any moment leaves
either the old file or the new one, never a torn one: `load(run_dir)` always finds a complete
checkpoint once one save has finished.

File format (little-endian)::

    offset  size  field
    0       8     magic b"AGPECKPT"
    8       4     format version (uint32, currently 1)
    12      4     meta length M (uint32): bytes of UTF-8 JSON
    16      8     payload length N (uint64)
    24      32    SHA-256 of the M + N bytes that follow the header
    56      M     meta, a JSON object
    56 + M  N     payload: flax msgpack of `flax.serialization.to_state_dict(tree)`

Typed PRNG keys (`jax.random.key`) are stored as their raw uint32 key data; `load` with a
`like` template wraps them back into typed keys of the template's implementation. Arrays are
stored as raw bytes, so every dtype round-trips bit for bit (NaN payloads included).

Retention (`save(..., keep=k)`): names `iter_<digits>` are periodic checkpoints, and only the
k with the highest iteration numbers are kept. Every other name ("best", "final", ...) is
protected and never removed, and neither is the checkpoint `latest` names.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import struct
import tempfile
from collections.abc import Collection
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

MAGIC = b"AGPECKPT"
VERSION = 1
_HEADER = struct.Struct("<8sIIQ32s")
_SUFFIX = ".ckpt"
_PERIODIC = re.compile(r"iter_(\d+)\.ckpt")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
# Temp files are dotfiles ending in .tmp (never matched as checkpoints) that carry the
# writer's pid, so a later save can tell a dead writer's leftovers from a live writer's.
_TEMP = re.compile(r"\..+\.(\d+)\.[^.]*\.tmp")


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupt, of an unknown format, or does not fit the template."""


def checkpoint_dir(run_dir: str | os.PathLike) -> Path:
    """The folder holding a run's checkpoints and its `latest` pointer."""
    return Path(run_dir) / "checkpoints"


def _fsync_dir(directory: Path) -> None:
    # Makes the rename itself durable; not every platform can open a directory.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: str | os.PathLike, data: bytes) -> None:
    """Replace `path` with `data` so that readers only ever see the old or the new content."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(
        dir=path.parent, prefix=f".{path.name}.{os.getpid()}.", suffix=".tmp"
    )
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _remove_stale_temps(directory: Path) -> None:
    """Delete temp files left by writers that died mid-write (killed, out of memory)."""
    for p in directory.glob(".*.tmp"):
        m = _TEMP.fullmatch(p.name)
        if m is None:
            continue
        try:
            os.kill(int(m.group(1)), 0)
        except ProcessLookupError:
            with contextlib.suppress(OSError):
                p.unlink()
        except (OSError, OverflowError):
            pass  # alive but not ours (PermissionError), or not a pid at all: leave it


def _is_key(x: Any) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _encode_keys(state: Any) -> Any:
    """The state dict with typed PRNG keys replaced by their uint32 key data."""
    if isinstance(state, dict):
        return {k: _encode_keys(v) for k, v in state.items()}
    return jax.random.key_data(state) if _is_key(state) else state


def _json_default(obj: Any) -> Any:
    # numpy and jax scalars in meta (a step count, a loss) become plain numbers.
    if hasattr(obj, "item") and np.ndim(obj) == 0:
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON-serializable")


def save(
    run_dir: str | os.PathLike, name: str, tree: Any, meta: dict, keep: int | None = None
) -> Path:
    """Atomically write `run_dir/checkpoints/<name>.ckpt`, then point `latest` at it."""
    name = name.removesuffix(_SUFFIX)
    if not _NAME.fullmatch(name) or name == "latest":
        raise ValueError(f"checkpoint name {name!r} must be a plain file name like 'iter_000100'")
    if not isinstance(meta, dict):
        raise TypeError(f"meta must be a dict, got {type(meta).__name__}")
    if keep is not None and keep < 1:
        raise ValueError(f"keep = {keep} must be at least 1 (or None to keep everything)")
    try:
        meta_bytes = json.dumps(meta, default=_json_default).encode()
    except (TypeError, ValueError) as e:
        raise TypeError(f"meta is not JSON-serializable: {e}") from e
    payload = serialization.msgpack_serialize(_encode_keys(serialization.to_state_dict(tree)))
    body = meta_bytes + payload
    header = _HEADER.pack(
        MAGIC, VERSION, len(meta_bytes), len(payload), hashlib.sha256(body).digest()
    )

    directory = checkpoint_dir(run_dir)
    directory.mkdir(parents=True, exist_ok=True)
    _remove_stale_temps(directory)
    path = directory / f"{name}{_SUFFIX}"
    atomic_write(path, header + body)
    atomic_write(directory / "latest", f"{path.name}\n".encode())
    if keep is not None:
        periodic = [p for p in list_checkpoints(run_dir) if _PERIODIC.fullmatch(p.name)]
        for p in periodic[:-keep]:
            if p != path:
                p.unlink(missing_ok=True)
    return path


def _sort_key(p: Path) -> tuple:
    m = _PERIODIC.fullmatch(p.name)
    return (0, int(m.group(1)), p.name) if m else (1, 0, p.name)


def list_checkpoints(run_dir: str | os.PathLike) -> list[Path]:
    """A run's checkpoint files: periodic ones by iteration number, then the others by name."""
    directory = checkpoint_dir(run_dir)
    if not directory.is_dir():
        return []
    found = [p for p in directory.glob(f"*{_SUFFIX}") if not p.name.startswith(".") and p.is_file()]
    return sorted(found, key=_sort_key)


def latest(run_dir: str | os.PathLike) -> Path | None:
    """The checkpoint `run_dir/checkpoints/latest` names, or None before the first save."""
    pointer = checkpoint_dir(run_dir) / "latest"
    try:
        target = pointer.read_text().strip()
    except FileNotFoundError:
        return None
    if not _NAME.fullmatch(target) or not target.endswith(_SUFFIX):
        raise CheckpointError(f"{pointer} is corrupt: it should name a .ckpt file, not {target!r}")
    path = pointer.parent / target
    if not path.is_file():
        raise CheckpointError(f"{pointer} names {target}, which does not exist")
    return path


def _read(path: Path) -> tuple[dict, dict]:
    """(raw state dict, meta) of a verified checkpoint file."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise CheckpointError(f"cannot read checkpoint {path}: {e.strerror}") from None
    if data[: len(MAGIC)] != MAGIC[: len(data)]:
        raise CheckpointError(f"{path} is not an AgilePE checkpoint (bad magic bytes)")
    if len(data) < _HEADER.size:
        raise CheckpointError(
            f"checkpoint {path} is truncated: {len(data)} bytes, shorter than its header"
        )
    _, version, meta_len, payload_len, digest = _HEADER.unpack_from(data)
    if version != VERSION:
        raise CheckpointError(
            f"checkpoint {path} has format version {version}; this code reads {VERSION}"
        )
    expected = _HEADER.size + meta_len + payload_len
    if len(data) < expected:
        raise CheckpointError(f"checkpoint {path} is truncated: {len(data)} of {expected} bytes")
    if len(data) > expected:
        raise CheckpointError(
            f"checkpoint {path} is corrupt: {len(data) - expected} bytes after its end"
        )
    body = memoryview(data)[_HEADER.size :]
    if hashlib.sha256(body).digest() != digest:
        raise CheckpointError(f"checkpoint {path} is corrupt: SHA-256 checksum mismatch")
    # The checksum matched, so a failure below means a writer bug, not a damaged file.
    try:
        meta = json.loads(bytes(body[:meta_len]))
        state = serialization.msgpack_restore(bytes(body[meta_len:]))
    except Exception as e:
        raise CheckpointError(f"checkpoint {path} cannot be decoded: {e}") from None
    return state, meta


def _describe(x: Any) -> tuple[tuple, np.dtype]:
    if _is_key(x):
        x = jax.random.key_data(x)
    if hasattr(x, "shape") and hasattr(x, "dtype"):
        return tuple(x.shape), np.dtype(x.dtype)
    a = np.asarray(x)
    return a.shape, a.dtype


def _fit(
    template: Any, loaded: Any, where: str, path: Path, added: frozenset[str] = frozenset()
) -> Any:
    """`loaded` checked against and converted to the leaf types of `template`; a key in
    `added` that `loaded` lacks keeps the template's value."""

    def fail(what: str) -> CheckpointError:
        return CheckpointError(f"incompatible checkpoint: {what} (in {path})")

    if isinstance(template, dict):
        if not isinstance(loaded, dict):
            raise fail(f"{where or '<root>'} is a leaf, expected a subtree")
        out = {}
        for k, v in template.items():
            sub = f"{where}/{k}" if where else str(k)
            if k not in loaded:
                if k in added:
                    out[k] = v
                    continue
                raise fail(f"{sub} is missing")
            out[k] = _fit(v, loaded[k], sub, path, added)
        extra = [k for k in loaded if k not in template]
        if extra:
            raise fail(f"{where + '/' if where else ''}{extra[0]} is not in the template")
        return out
    if isinstance(loaded, dict):
        raise fail(f"{where or '<root>'} is a subtree, expected a leaf")
    (t_shape, t_dtype), (l_shape, l_dtype) = _describe(template), _describe(loaded)
    if l_shape != t_shape:
        raise fail(f"{where} has shape {l_shape}, expected {t_shape}")
    if l_dtype != t_dtype:
        raise fail(f"{where} has dtype {l_dtype}, expected {t_dtype}")
    if _is_key(template):
        return jax.random.wrap_key_data(jnp.asarray(loaded), impl=jax.random.key_impl(template))
    if isinstance(template, jax.Array):
        return jnp.asarray(loaded)
    return loaded


def load(
    path_or_run_dir: str | os.PathLike, like: Any = None, added: Collection[str] = ()
) -> tuple[Any, dict]:
    """(tree, meta) from a checkpoint file, or from a run dir's `latest`; verified end to end.

    `added` names fields (dict keys at any depth of `like`) that a newer version added to the
    state: a checkpoint written before them loads with the template's values there."""
    p = Path(path_or_run_dir)
    if p.is_dir():
        found = latest(p)
        if found is None:
            raise CheckpointError(
                f"no checkpoint in {p}: {checkpoint_dir(p) / 'latest'} does not exist"
            )
        p = found
    elif not p.exists():
        raise CheckpointError(f"no such checkpoint or run directory: {p}")
    state, meta = _read(p)
    if like is None:
        return state, meta
    fitted = _fit(serialization.to_state_dict(like), state, "", p, frozenset(added))
    return serialization.from_state_dict(like, fitted), meta
