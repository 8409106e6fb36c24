"""Saving and loading checkpoints and models: atomic, and never executing code from a file.

A checkpoint is written to a temporary file in the same folder, flushed to disk, and
renamed over the old one: a reader sees the old file or the new one, never a half
written one, even when the writer is killed with SIGKILL mid-write. Files are loaded
with ``torch.load(weights_only=True)``: only tensors and plain containers are
unpickled, so a crafted file cannot run code. Each file carries a `kind` and a format
`version`, checked on load.
"""

from __future__ import annotations

import os
import pickle
import shutil
import zipfile
from pathlib import Path

import torch

from .errors import CheckpointError

FORMAT_VERSION = 1
MIN_FREE_BYTES = 50 * 2**20  # refuse to start a run with less free space than this


def save_atomic(payload: dict, path: Path, kind: str, version: int = FORMAT_VERSION) -> None:
    """Write `payload` with its `kind` and format `version` to `path`, atomically."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            torch.save({"kind": kind, "version": version, **payload}, f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except (OSError, RuntimeError) as exc:  # torch.save reports a full disk as RuntimeError ("unexpected pos")
        reason = getattr(exc, "strerror", None) or _write_failure(path.parent, exc)
        _discard(tmp)
        raise CheckpointError(f"cannot write {kind} '{path}': {reason}; the previous file is kept") from exc
    _fsync_dir(path.parent)
    _remove_orphans(path)


def write_text_atomic(path: Path, text: str) -> None:
    """A text file (metrics.json) replaced in one step like a checkpoint: never seen half written."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        reason = exc.strerror or _write_failure(path.parent, exc)
        _discard(tmp)
        raise CheckpointError(f"cannot write '{path}': {reason}; the previous file is kept") from exc


def _discard(tmp: Path) -> None:
    """Remove a partial temporary file; on a read-only disk even that fails (EROFS), and it was never made."""
    try:
        tmp.unlink(missing_ok=True)
    except OSError:
        pass


def _write_failure(folder: Path, exc: BaseException) -> str:
    """Why a write failed, in words: torch's own message for a full disk names a file position."""
    try:
        free = shutil.disk_usage(folder).free  # measured before the partial file is removed
    except OSError:
        free = None
    if free is not None and free < 2**20:
        return f"No space left on device ({free // 1024} KiB free)"
    return str(exc).splitlines()[0] if str(exc) else type(exc).__name__


def _remove_orphans(path: Path) -> None:
    """Delete temporary files left by writers that were killed mid-write."""
    for orphan in path.parent.glob(f".{path.name}.*.tmp"):
        try:
            os.kill(int(orphan.name.split(".")[-2]), 0)
        except ProcessLookupError:
            orphan.unlink(missing_ok=True)
        except (ValueError, PermissionError):
            pass


def load(path: Path, kind: str, versions: tuple[int, ...] = (FORMAT_VERSION,)) -> dict:
    """The payload of a file of this `kind` in one of the format `versions` this wvn reads."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{kind} '{path}' does not exist")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(
            f"{kind} '{path}' holds objects other than tensors and plain data, so it is not loaded "
            f"(loading could run code from the file): {str(exc).splitlines()[0]}"
        ) from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        raise CheckpointError(f"{kind} '{path}' is corrupt or not a wvn file: {str(exc).splitlines()[0]}") from None
    if not isinstance(payload, dict) or payload.get("kind") != kind:
        found = payload.get("kind") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointError(f"'{path}' is not a {kind} (found kind {found!r})")
    if payload.get("version") not in versions:
        readable = f"version {versions[0]}" if len(versions) == 1 else \
            f"versions {', '.join(map(str, versions[:-1]))} and {versions[-1]}"
        raise CheckpointError(f"{kind} '{path}' has format version {payload.get('version')!r}; this wvn reads {readable}")
    return payload


def check_writable(folder: Path, need_bytes: int = MIN_FREE_BYTES) -> None:
    """Fail before a run starts if its output folder cannot take its files."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".write-probe-{os.getpid()}"
        probe.write_bytes(b"ok")
        probe.unlink()
    except OSError as exc:
        raise CheckpointError(
            f"output folder '{folder}' is not writable ({exc.strerror or exc}); choose another with --out"
        ) from None
    free = shutil.disk_usage(folder).free
    if free < need_bytes:
        raise CheckpointError(
            f"output folder '{folder}' has {free / 2**20:.1f} MiB free; a run needs at least "
            f"{need_bytes / 2**20:.0f} MiB for its checkpoints and pictures"
        )


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
