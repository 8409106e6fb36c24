"""The process backend of `wvn study`: cells to worker processes on this machine, one cell at a time each.

A worker is ``python -m wvn_plugins.runtime.study THREADS`` (`serve`): torch and the
runtime are imported once per worker, not once per cell, and `start` launches the workers
before the study is loaded, so those ~4 s of imports overlap its checks and the CLI's own
imports (this module imports nothing heavy for that reason). Cell folders go in on its
stdin, one exit status per cell comes back on its stdout; everything a cell prints
(tracebacks included) goes to the cell's log.txt. A cell that raises fails alone; a
worker that dies (a segfault, the OOM killer) fails only the cell it ran and the next
cell gets a fresh one.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

from ...core.errors import ConfigError
from .cells import LOG, Cell, Status, prepare

if TYPE_CHECKING:
    from ..run import StopSignals


class ProcessPool:
    """`workers` worker processes of `threads` torch threads each (`OMP_NUM_THREADS` and the like too).

    Workers live in sessions of their own: Ctrl-C (or SIGTERM) reaches the study, which
    stops each running cell once with SIGTERM (the replay checkpoints: the next
    invocation resumes).
    """

    def __init__(self, workers: int, threads: int | None = None):
        """`threads` None: the cores shared out among the workers."""
        check_workers(workers, threads)
        self.workers, self.threads = workers, threads or max(1, (os.cpu_count() or 1) // max(1, workers))
        self._started: list[subprocess.Popen] = []  # launched by `start`, not given a cell yet

    @property
    def description(self) -> str:
        return f"{self.workers} workers x {self.threads} torch threads"

    def start(self) -> ProcessPool:
        """Launch the workers now (`run` would launch them as it needs them): each imports torch and the
        runtime while the caller still loads and checks the study. `close` stops those `run` did not use."""
        while len(self._started) < self.workers:
            self._started.append(self._launch())
        return self

    def close(self) -> None:
        """Stop the workers `start` launched that no cell went to (a study that failed its checks, or had
        fewer cells than workers)."""
        for proc in self._started:
            proc.terminate()
            proc.wait()
        self._started.clear()

    def _launch(self) -> subprocess.Popen:
        env = {**os.environ, "PYTHONUNBUFFERED": "1",
               **{k: str(self.threads) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}}
        return subprocess.Popen([sys.executable, "-m", "wvn_plugins.runtime.study", str(self.threads)], env=env,
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, start_new_session=True)

    def run(self, cells: list[Cell], states: dict[str, str], out: Path,
            done: Callable[[Cell, Status, float], None], tick: Callable[[], None] | None = None,
            before: Sequence[Cell] = ()) -> None:
        from ..run import StopSignals

        first, pending = deque(before), deque(cells)
        finished: queue.Queue[tuple[Cell, Status, float]] = queue.Queue()
        live: set[subprocess.Popen] = set()
        lock, stopping = threading.Condition(), threading.Event()
        first_left = [len(first)]  # `before` jobs not ended yet: no cell starts until they all have

        def take() -> tuple[Cell, bool] | None:
            """The next job of `before` (True), else once they all ended the next cell (False); None: no more."""
            with lock:
                lock.wait_for(lambda: first or not first_left[0] or stopping.is_set())
                if stopping.is_set() or not (first or pending):
                    return None
                return (first.popleft(), True) if first else (pending.popleft(), False)

        def feed() -> None:
            """One worker's thread: the next cell to it, its answer back; a fresh worker after one died."""
            proc = None
            while (took := take()) is not None:
                cell, is_first = took
                with lock:
                    if proc is None:
                        proc = self._started.pop() if self._started else self._launch()
                        live.add(proc)
                assert proc.stdin is not None and proc.stdout is not None  # both are pipes
                begin = time.monotonic()
                try:
                    folder = prepare(cell, out, states[cell.name])
                    proc.stdin.write(f"{folder}\n")
                    proc.stdin.flush()
                    answer = proc.stdout.readline().strip()
                except OSError as exc:  # a full disk, or the worker gone before it read the cell
                    answer = "" if proc.poll() is not None else f"cannot prepare its folder: {exc}"
                rc: Status
                if answer.lstrip("-").isdigit():
                    rc = int(answer)
                elif answer:
                    rc = answer
                else:  # the worker died with the cell
                    with lock:
                        live.discard(proc)
                    rc = f"its worker process died ({_exit(proc.wait())})"
                    proc = None
                finished.put((cell, rc, time.monotonic() - begin))
                if is_first:
                    with lock:
                        first_left[0] -= 1
                        lock.notify_all()
            if proc is not None:
                assert proc.stdin is not None
                proc.stdin.close()
                proc.wait()
                with lock:
                    live.discard(proc)

        most = max(len(first), len(pending))
        feeders = [threading.Thread(target=feed, daemon=True) for _ in range(min(self.workers, most))]
        for feeder in feeders:
            feeder.start()
        try:
            with StopSignals() as signals:  # SIGTERM stops the study like Ctrl-C
                for _ in range(len(cells) + len(before)):
                    done(*_next_done(finished, feeders, signals, tick))
        except KeyboardInterrupt:
            with lock:
                stopping.set()
                lock.notify_all()
                for proc in live:
                    proc.terminate()
            for feeder in feeders:
                feeder.join()
            raise
        for feeder in feeders:
            feeder.join()
        self.close()  # workers started for cells there were not


def check_workers(workers: int, threads: int | None) -> None:
    """--workers and --threads, whatever the backend: integers >= 1 (threads None: chosen for them)."""
    if workers < 1 or (threads is not None and threads < 1):
        raise ConfigError(f"--workers {workers}, --threads {threads}: expected integers >= 1")


def _next_done(finished: queue.Queue, feeders: list[threading.Thread], signals: StopSignals,
               tick: Callable[[], None] | None = None):
    """The next (cell, status, seconds) a feeder thread reports; `tick()` every half second meanwhile."""
    while True:
        try:
            return finished.get(timeout=0.5)
        except queue.Empty:
            if tick is not None:
                tick()
            if signals.requested:
                raise KeyboardInterrupt from None
            if not any(feeder.is_alive() for feeder in feeders):
                raise RuntimeError("every study worker thread stopped") from None


def _exit(rc: int) -> str:
    if rc < 0:
        try:
            return f"signal {signal.Signals(-rc).name}"
        except ValueError:
            return f"signal {-rc}"
    return f"exit status {rc}"


def serve(threads: int) -> None:
    """A worker process: cell folders come in on stdin, one exit status per cell goes out on stdout;
    everything a cell prints (tracebacks included) goes to its log.txt."""
    import traceback

    from ...core.errors import WvnError
    from .worker import run_cell, warm_up

    answers = os.fdopen(os.dup(1), "w")
    quiet = os.open(os.devnull, os.O_WRONLY)
    os.dup2(quiet, 1)  # nothing else may write into the answers
    os.dup2(quiet, 2)  # nor, between cells, to the study's terminal (the study says once what the registry says)
    warm_up()  # before the first cell arrives: the imports overlap the study's own start
    for line in sys.stdin:
        folder = Path(line.strip())
        with open(folder / LOG, "a") as log:
            os.dup2(log.fileno(), 1)
            os.dup2(log.fileno(), 2)
            try:
                rc = run_cell(folder, threads)
            except WvnError as exc:
                print(f"error: {exc}")
                rc = 2
            except Exception:  # noqa: BLE001  (any bug fails this cell only; the traceback is in its log)
                traceback.print_exc()
                rc = 1
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(quiet, 1)
            os.dup2(quiet, 2)
        answers.write(f"{rc}\n")
        answers.flush()
    # No more cells: each cell's files are written and closed. Leave as multiprocessing's children do,
    # without the interpreter's teardown, which took ~1.6 s after a cell while the study waited for
    # its workers before writing its tables.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
