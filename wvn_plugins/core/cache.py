"""The feature cache's store: a folder of entries, each a few named arrays under a hex key
(docs/features.md, "Feature cache"; the keys are `wvn_plugins.pipeline.cache`'s).

An entry keeps its arrays exactly (float32 stays float32). It is written to a temporary
file and renamed, so several processes may write one folder at once and each reader
sees a whole entry; it ends with a SHA-256 of its bytes, so a damaged entry is found,
removed and recomputed, never used. Beyond the folder's limit the least recently used
entries go. A folder that cannot be written (read-only, full) is read from as far as it
can be and said so once: the run goes on.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
import sys
import threading
from pathlib import Path
from typing import Callable

import numpy as np

MAGIC = b"WVNFC1\n"
DEFAULT_LIMIT = 20 * 2**30  # bytes
_DIGEST = 32  # SHA-256 at each entry's end
_SIZE = struct.Struct("<Q")


def parse_size(text: str) -> int:
    """'20G', '500M', '1.5T' or a number of bytes -> bytes."""
    value = str(text).strip().upper().removesuffix("B")
    scale = {"K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}.get(value[-1:], 1)
    try:
        size = float(value[:-1] if scale > 1 else value) * scale
    except ValueError:
        size = -1
    if not size > 0:
        raise ValueError(f"cache size {text!r}: expected a positive size such as 20G, 500M or 1000000 (bytes)")
    return int(size)


class FeatureCache:
    """A folder of entries, each a dict of named arrays under a hex key.

    `warn` gets one line when the folder cannot be written (first failure only); `limit`
    is the folder's size in bytes beyond which the least recently used entries go.
    """

    def __init__(self, folder: str | Path, limit: int = DEFAULT_LIMIT,
                 warn: Callable[[str], None] | None = None):
        self.folder = Path(folder)
        self.limit = int(limit)
        self.warn = warn or (lambda line: print(line, file=sys.stderr, flush=True))
        self.counts = {"hits": 0, "stored": 0, "damaged": 0, "evicted": 0}
        self.unwritable: str | None = None  # why writing stopped
        self._size: int | None = None  # what this process believes the folder holds (scanned when it matters)
        self._lock = threading.Lock()

    # --- entries ----------------------------------------------------------------------------

    def path(self, key: str) -> Path:
        return self.folder / key[:2] / f"{key}.bin"

    def get(self, key: str) -> dict[str, np.ndarray] | None:
        """The entry's arrays; None when there is none or it is damaged (then it is removed)."""
        path = self.path(key)
        try:
            with open(path, "rb") as f:
                # read straight into a writable buffer (the arrays are views of it, torch.from_numpy wants them
                # writable): bytearray(f.read()) made a second copy, 0.2 ms of each 0.3 ms read
                data = bytearray(os.fstat(f.fileno()).st_size)
                del data[f.readinto(data):]  # a shorter read: what was there, as f.read() gave
        except OSError:
            return None
        arrays = _decode(data)
        if arrays is None:
            self._count("damaged")
            try:
                path.unlink()
            except OSError:
                pass
            return None
        try:
            os.utime(path)  # recently used: evicted last
        except OSError:
            pass
        self._count("hits")
        return arrays

    def put(self, key: str, arrays: dict[str, np.ndarray]) -> None:
        """Store an entry atomically; a folder that cannot take it is said so once and not written again."""
        if self.unwritable is not None:
            return
        path = self.path(key)
        data = _encode(arrays)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{id(data):x}.tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        except OSError as exc:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
            with self._lock:  # the backbone's and the subsampler's threads may both fail at once: one line
                if self.unwritable is not None:
                    return
                self.unwritable = exc.strerror or str(exc)
            self.warn(f"feature cache {self.folder}: cannot write ({self.unwritable}); the run goes on "
                      "without storing features there")
            return
        with self._lock:  # the backbone's and the subsampler's threads store into one cache
            self.counts["stored"] += 1
            if self._size is None:
                self._size = self.info()["bytes"]
            else:
                self._size += len(data)
            if self._size > self.limit:
                self.evict()

    def _count(self, what: str) -> None:
        with self._lock:  # counted from the backbone's and the subsampler's threads
            self.counts[what] += 1

    # --- the folder -------------------------------------------------------------------------

    def _entries(self) -> list[tuple[float, int, Path]]:
        found: list[tuple[float, int, Path]] = []
        if not self.folder.is_dir():
            return found
        for sub in os.scandir(self.folder):
            if not sub.is_dir():
                continue
            for entry in os.scandir(sub.path):
                if entry.name.endswith(".bin"):
                    try:
                        stat = entry.stat()
                    except OSError:  # evicted by another process meanwhile
                        continue
                    found.append((stat.st_mtime, stat.st_size, Path(entry.path)))
        return found

    def info(self) -> dict:
        entries = self._entries()
        return {"folder": str(self.folder), "entries": len(entries), "bytes": sum(size for _, size, _ in entries),
                "limit": self.limit}

    def evict(self, to: float = 0.9) -> None:
        """Remove the least recently used entries until the folder holds at most `to` x its limit."""
        entries = sorted(self._entries())
        total = sum(size for _, size, _ in entries)
        for _, size, path in entries:
            if total <= self.limit * to:
                break
            try:
                path.unlink()
                self.counts["evicted"] += 1
            except FileNotFoundError:  # another process evicted it
                pass
            except OSError:
                break
            total -= size
        self._size = total

    def clear(self) -> int:
        """Remove every entry (and temporary file); returns the bytes freed."""
        freed = 0
        for _, size, path in self._entries():
            path.unlink(missing_ok=True)
            freed += size
        if self.folder.is_dir():
            for sub in os.scandir(self.folder):
                if sub.is_dir():
                    for entry in os.scandir(sub.path):
                        if entry.name.endswith(".tmp"):
                            os.unlink(entry.path)
                    try:
                        os.rmdir(sub.path)
                    except OSError:
                        pass
        self._size = 0
        return freed

    def summary(self) -> str:
        c = self.counts
        line = (f"feature cache {self.folder}: {c['hits']} entries used, {c['stored']} stored"
                + (f", {c['damaged']} damaged ones recomputed" if c["damaged"] else "")
                + (f", {c['evicted']} evicted" if c["evicted"] else ""))
        return line + (f"; not written ({self.unwritable})" if self.unwritable else "")


def _encode(arrays: dict[str, np.ndarray]) -> bytes:
    """MAGIC, header length, JSON header (names, dtypes, shapes), the arrays' bytes, SHA-256 of all that."""
    arrays = {name: np.asarray(a, order="C") for name, a in arrays.items()}  # (ascontiguousarray makes 0-d 1-d)
    header = json.dumps([[name, a.dtype.str, list(a.shape)] for name, a in arrays.items()]).encode()
    body = b"".join([MAGIC, _SIZE.pack(len(header)), header, *(a.tobytes() for a in arrays.values())])
    return body + hashlib.sha256(body).digest()


def _decode(data: bytearray) -> dict[str, np.ndarray] | None:
    """The arrays of an entry, or None when its checksum, magic or layout is wrong."""
    body, digest = memoryview(data)[:-_DIGEST], bytes(data[-_DIGEST:])
    if len(data) < len(MAGIC) + _SIZE.size + _DIGEST or hashlib.sha256(body).digest() != digest \
            or bytes(body[:len(MAGIC)]) != MAGIC:
        return None
    at = len(MAGIC)
    (length,) = _SIZE.unpack_from(body, at)
    at += _SIZE.size
    try:
        header = json.loads(bytes(body[at:at + length]))
        at += length
        out = {}
        for name, dtype, shape in header:
            dt = np.dtype(dtype)
            n = int(np.prod(shape)) * dt.itemsize
            out[name] = np.frombuffer(body[at:at + n], dtype=dt).reshape(shape)
            at += n
    except (ValueError, TypeError):
        return None
    return out if at == len(body) else None
