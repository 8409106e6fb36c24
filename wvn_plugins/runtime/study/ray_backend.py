"""The Ray backend of `wvn study --backend ray` (docs/studies.md, "On a cluster"): each cell a Ray task.

A task declares the CPUs (the study's torch threads) and GPUs a cell needs, runs the
cell through `worker.run_cell` in a Ray worker process and returns its exit status;
everything the cell prints (tracebacks included) goes to the cell's log.txt, as with the
process pool. A task whose worker dies (a segfault, the OOM killer, a node lost) is
retried by Ray (`retries` times; the cell continues from its checkpoint); a cell that
raises fails alone. The cell folders and the feature cache are paths: every node must see
them at the same place (a shared file system); so must the recordings, unless `ship`: then
each recording goes into Ray's object store once and each node unpacks it once into its
temporary folder (`--ship-recordings`).

Ray is an optional extra (`pip install wvn-plugins[ray]`): nothing else imports this module.
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import socket
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Callable, Sequence

from ...core.errors import ConfigError
from ..run import StopSignals
from .cells import Cell, Status, prepare
from .worker import warm_up


class RayBackend:
    """Cells as Ray tasks on the cluster at `address` (None: a local Ray instance of this machine's CPUs).

    `threads`: torch threads (and so CPUs declared) per cell; `gpus`: GPUs declared per cell."""

    def __init__(self, address: str | None = None, threads: int = 1, gpus: float = 0, retries: int = 2,
                 ship: bool = False):
        self.address, self.threads, self.gpus, self.retries = address, threads, gpus, retries
        self.ship = ship  # recordings go to the nodes in Ray's object store, not through a shared file system
        self._ray = None
        self._warming: list = []  # the warm-up tasks' references (`connect`)

    @property
    def description(self) -> str:
        return (f"Ray at {self.address}" if self.address else "a local Ray instance") + \
            f", {self.threads} CPU{'s' * (self.threads > 1)}{f' and {self.gpus:g} GPU' if self.gpus else ''} per cell"

    @property
    def workers(self) -> int:
        """The cells the cluster runs at once (its CPUs, and GPUs where cells declare some, per cell): the
        feature pre-pass's jobs per group of cells."""
        resources = self.connect().cluster_resources()
        fit = [resources.get("CPU", 1) // self.threads] + ([resources.get("GPU", 0) // self.gpus] if self.gpus else [])
        return max(1, int(min(fit)))

    def connect(self):
        """Ray, connected: a refusal that says what to install, or which address does not answer."""
        if self._ray is not None:
            return self._ray
        try:
            import ray
        except ImportError:
            raise ConfigError("--backend ray needs Ray: pip install 'wvn-plugins[ray]' (or pip install ray)") from None
        if self.address not in (None, "auto"):
            _reachable(self.address)
        try:
            ray.init(address=self.address, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
        except ConnectionError as exc:
            raise ConfigError(f"--address {self.address}: no Ray cluster answers there ({exc}); start one with "
                              "`ray start --head` or leave out --address for a local one") from None
        self._ray = ray
        if self.address is None:  # this machine's own instance: its slots are few and will all run cells
            # One task per slot imports what a cell needs while the driver loads the study, as the process
            # pool's workers do (Ray reuses the worker process); nothing waits for them. A cluster's nodes
            # import at their first task.
            warm = ray.remote(num_cpus=self.threads, num_gpus=self.gpus)(warm_up)
            self._warming = [warm.remote() for _ in range(self.workers)]
        return ray

    def run(self, cells: list[Cell], states: dict[str, str], out: Path,
            done: Callable[[Cell, Status, float], None], tick: Callable[[], None] | None = None,
            before: Sequence[Cell] = ()) -> None:
        ray = self.connect()
        task = ray.remote(num_cpus=self.threads, num_gpus=self.gpus, max_retries=self.retries)(ray_cell)
        shipped: dict[str, tuple] = {}  # recording folder -> (its archive's digest, the archive in the object store)
        if self.ship:
            for recording in dict.fromkeys(_recording(cell) for cell in [*before, *cells]):
                archive = pack(recording)
                shipped[recording] = (hashlib.sha256(archive).hexdigest(), ray.put(archive))
        pending: dict = {}
        try:
            with StopSignals() as signals:  # SIGTERM stops the study like Ctrl-C
                for batch in (before, cells):  # the pre-pass's jobs all end before a cell starts
                    for cell in batch:
                        try:
                            folder = prepare(cell, out, states[cell.name])
                        except OSError as exc:
                            done(cell, f"cannot prepare its folder: {exc}", 0.0)
                            continue
                        ship = shipped.get(_recording(cell), (None, None))
                        pending[task.remote(str(folder), self.threads, *ship)] = (cell, time.monotonic())
                    while pending:
                        ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
                        if tick is not None:
                            tick()
                        if signals.requested:
                            raise KeyboardInterrupt
                        for ref in ready:
                            cell, begin = pending.pop(ref)
                            done(cell, _status(ray, ref), time.monotonic() - begin)
        except KeyboardInterrupt:
            for ref in pending:  # a KeyboardInterrupt in each running task: its replay checkpoints
                ray.cancel(ref)
            raise


def ray_cell(folder: str, threads: int, digest: str | None = None, archive: bytes | None = None) -> int:
    """A Ray task: one cell, its output (tracebacks included) into its log.txt; returns the exit status.
    `archive` (Ray hands over the object store's copy): the cell's recording, unpacked on this node once."""
    import traceback

    from ...core.errors import WvnError
    from .cells import LOG
    from .worker import run_cell

    saved = os.dup(1), os.dup(2)
    with open(Path(folder) / LOG, "a") as log:
        log.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} Ray task on {socket.gethostname()}, pid {os.getpid()}\n")
        log.flush()
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            recording = unpack(digest, archive) if digest and archive is not None else None
            if recording is not None:
                print(f"recording shipped with the task, at {recording}", flush=True)
            return run_cell(Path(folder), threads, recording)
        except WvnError as exc:
            print(f"error: {exc}", flush=True)
            return 2
        except Exception:  # noqa: BLE001  (any bug fails this cell only; the traceback is in its log)
            traceback.print_exc()
            return 1
        finally:
            import sys

            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def _recording(cell: Cell) -> str:
    return cell.identity["prepass"]["recording"] if "prepass" in cell.identity else cell.identity["recording"]


def pack(folder: str) -> bytes:
    """A recording folder as a tar archive in memory (its images are PNG or JPEG already: not compressed again)."""
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        tar.add(folder, arcname=".")
    return buffer.getvalue()


def unpack(digest: str, archive: bytes) -> str:
    """The archive's recording in this node's temporary folder, unpacked by the first task that needs it
    (renamed into place whole, so tasks side by side each see all of it or unpack their own)."""
    target = Path(tempfile.gettempdir()) / "wvn-recordings" / digest
    if not (target / "recording.yaml").is_file():
        partial = target.with_name(f".{digest}.{os.getpid()}")
        shutil.rmtree(partial, ignore_errors=True)
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(partial, filter="data")
        try:
            os.rename(partial, target)
        except OSError:  # another task on this node was first
            shutil.rmtree(partial, ignore_errors=True)
    return str(target)


def _status(ray, ref) -> Status:
    try:
        return int(ray.get(ref))
    except ray.exceptions.TaskCancelledError:
        return "cancelled"
    except ray.exceptions.RayError as exc:  # the worker died more often than the retries allow, a node lost
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return f"its Ray worker died ({type(exc).__name__}: {first})"


def _reachable(address: str) -> None:
    """A HOST:PORT (or ray://HOST:PORT) that does not answer is refused at once, naming it."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"--address {address}: expected HOST:PORT of a Ray head node (`ray start --head` "
                          "prints it), e.g. 10.0.0.5:6379")
    try:
        socket.create_connection((host, int(port)), timeout=5).close()
    except OSError as exc:
        raise ConfigError(f"--address {address}: no Ray cluster answers there ({exc.strerror or exc}); start one "
                          "with `ray start --head` or leave out --address for a local one") from None
