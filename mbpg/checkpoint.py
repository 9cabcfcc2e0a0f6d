"""Checkpoints: atomic writes, ``weights_only`` loading and a checksum over the payload.

``torch.load`` in 2.13 loads a file with flipped bytes inside a tensor silently, so the state is
serialised to bytes, hashed with SHA-256, and both are stored in an outer container; loading
verifies the hash before the state is unpickled (with ``weights_only=True``) and used.
"""

from __future__ import annotations

import hashlib
import io
import os
import secrets
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import torch

FORMAT = "mbpg-checkpoint-v1"


class CheckpointError(ValueError):
    """A checkpoint that is missing, truncated, corrupted or of another format."""


def atomic_write(path: str | Path, write: Callable[[BinaryIO], None]) -> Path:
    """Write ``path`` through ``write(file)`` into a temporary file beside it, flushed to disk,
    then renamed over ``path``: a crash leaves the old file or the new one, never half of one.

    The file gets the mode of any newly created file (``0o666`` less the process's umask), not
    the owner-only mode of a private temporary file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
    for _ in range(100):
        tmp = path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp"
        try:
            fd = os.open(tmp, flags, 0o666)  # the kernel applies the umask, as for open(path, "w")
            break
        except FileExistsError:
            continue
    else:  # pragma: no cover - 100 collisions of 48 random bits
        raise FileExistsError(f"{path.parent}: no free temporary file name for {path.name}")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def save_checkpoint(path: str | Path, state: dict[str, Any]) -> Path:
    """Write ``state`` (tensors, numbers, strings, lists, dicts) to ``path`` atomically."""
    path = Path(path)
    buf = io.BytesIO()
    torch.save(state, buf)
    payload = buf.getvalue()
    outer = {
        "format": FORMAT,
        "sha256": hashlib.sha256(payload).hexdigest(),
        "payload": torch.frombuffer(bytearray(payload), dtype=torch.uint8),
    }
    return atomic_write(Path(path), lambda fh: torch.save(outer, fh))


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`; raise :class:`CheckpointError` naming
    the file and the reason if it is missing, truncated, corrupted or foreign, or if its payload
    cannot be unpickled with ``weights_only=True`` (every failure of the load is one)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        outer = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as exc:
        raise CheckpointError(
            f"{path}: not a readable checkpoint (truncated or foreign file): {exc}"
        ) from exc
    if not isinstance(outer, dict) or outer.get("format") != FORMAT:
        found = outer.get("format") if isinstance(outer, dict) else type(outer).__name__
        raise CheckpointError(f"{path}: expected format {FORMAT!r}, got {found!r}")
    try:
        payload = outer["payload"].numpy().tobytes()
    except Exception as exc:
        raise CheckpointError(f"{path}: no payload tensor in the checkpoint ({exc})") from exc
    digest = hashlib.sha256(payload).hexdigest()
    if digest != outer.get("sha256"):
        raise CheckpointError(
            f"{path}: checksum mismatch (file corrupted): stored {outer.get('sha256')}, computed {digest}"
        )
    try:
        # A payload with a matching checksum can still fail here (another writer's format, a
        # pickle of objects weights_only refuses): every failure is a CheckpointError, so the
        # caller can fall back to the previous checkpoint.
        return torch.load(io.BytesIO(payload), weights_only=True, map_location="cpu")
    except Exception as exc:
        raise CheckpointError(f"{path}: the checkpoint's payload cannot be loaded: {exc}") from exc


def numpy_generator_state(rng: np.random.Generator) -> dict[str, Any]:
    """A PCG64 ``numpy.random.Generator``'s state as checkpoint-safe data (``weights_only`` loading
    takes no 128-bit integers: they are stored as decimal strings)."""
    st = rng.bit_generator.state
    if st.get("bit_generator") != "PCG64":
        raise ValueError(f"rng: expected a PCG64 generator, got {st.get('bit_generator')!r}")
    return {
        "state": str(st["state"]["state"]),
        "inc": str(st["state"]["inc"]),
        "has_uint32": int(st["has_uint32"]),
        "uinteger": int(st["uinteger"]),
    }


def restore_numpy_generator(rng: np.random.Generator, saved: dict[str, Any]) -> None:
    """Put ``rng`` back in the state :func:`numpy_generator_state` recorded."""
    rng.bit_generator.state = {
        "bit_generator": "PCG64",
        "state": {"state": int(saved["state"]), "inc": int(saved["inc"])},
        "has_uint32": int(saved["has_uint32"]),
        "uinteger": int(saved["uinteger"]),
    }


LATEST = "latest.pt"
PREVIOUS = "previous.pt"


def save_rotating_checkpoint(directory: str | Path, state: dict[str, Any]) -> Path:
    """Write ``state`` as ``directory/latest.pt``, keeping the one it replaces as ``previous.pt``.

    The new checkpoint is written in full (atomically, flushed to disk) beside them first; then the
    old latest is renamed to ``previous.pt`` and the new one to ``latest.pt``. A crash between the
    two renames leaves ``previous.pt`` and no ``latest.pt``, which :func:`load_resumable_checkpoint`
    handles like a corrupted latest.
    """
    directory = Path(directory)
    latest, new = directory / LATEST, directory / f".{LATEST}.new"
    save_checkpoint(new, state)
    if latest.exists():
        os.replace(latest, directory / PREVIOUS)
    os.replace(new, latest)
    for stray in directory.glob(f".{new.name}.*.tmp"):  # left by a process killed mid-write
        stray.unlink(missing_ok=True)
    return latest


def load_resumable_checkpoint(directory: str | Path) -> tuple[dict[str, Any], Path] | None:
    """The newest good checkpoint in ``directory`` and its path; ``None`` if there is none at all.

    A missing, truncated or corrupted ``latest.pt`` next to a ``previous.pt`` gives a warning
    naming the file and the reason, and ``previous.pt`` is used; if neither is good,
    :class:`CheckpointError` names both reasons.
    """
    import warnings

    directory = Path(directory)
    latest, previous = directory / LATEST, directory / PREVIOUS
    if not latest.exists() and not previous.exists():
        return None
    try:
        return load_checkpoint(latest), latest
    except CheckpointError as exc:
        first = exc
    try:
        state = load_checkpoint(previous)
    except CheckpointError as exc:
        raise CheckpointError(f"no good checkpoint in {directory}: {first}; {exc}") from exc
    warnings.warn(f"{first}; resuming from {previous} instead", RuntimeWarning, stacklevel=3)
    return state, previous
