"""The feature process's hold on the learning process: started, fed, heard, stopped, made sure gone.

No wait is unbounded: every one blocks at most `POLL` at a time and checks that the
learning process still lives. When it dies, raises or hangs, the `LiveError` names it,
its pid and its exit code or exception. What it sends goes to the run's `handle`
callback; its last report (`Done`) is kept in `report`.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import signal
import time
from typing import Callable, TypeVar

from ...core.errors import WvnError
from . import learning_process
from . import messages as msg
from .learning_process import POLL, STOP_TIMEOUT

LEARNER_QUEUE = 16  # messages to the learning process (a frame ~0.1 MB; states go in batches)
RESULT_QUEUE = 8  # messages back (weights, training steps, the final report)
START_TIMEOUT = 180.0  # s for the learning process to import torch and build the learner
STATE_TIMEOUT = 30.0  # s a batch of states may wait for room before the learner counts as stuck

Message = TypeVar("Message", msg.Ready, msg.Done)


class LiveError(WvnError):
    """A process of the live runtime died, hung or raised; the message names which and how."""


class RemoteTraceback(Exception):
    """The traceback of an exception raised in the learning process (shown with ``wvn --debug``)."""

    def __str__(self) -> str:
        return "\n" + self.args[0]


class Supervisor:
    """The learning process, a child started with 'spawn' that runs `learning_process.main(*args)`.

    `handle(message)` is called for every message it sends (weights, steps, its report);
    a `Failed` message raises `LiveError` instead, with the remote traceback as its cause.
    """

    def __init__(self, args: tuple, handle: Callable[[msg.FromLearner], None]):
        context = mp.get_context("spawn")
        self.to_learner = context.Queue(LEARNER_QUEUE)
        self.from_learner = context.Queue(RESULT_QUEUE)
        self.process = context.Process(target=learning_process.main, name="wvn-learner", daemon=True,
                                       args=(*args, self.to_learner, self.from_learner))
        self.handle = handle
        self.started = False
        self.ready = False  # it sent Ready: it imported torch and built its learner
        self.report: msg.LearnerReport | None = None  # from its Done: it finished and reads no more

    @property
    def pid(self) -> int | None:
        return self.process.pid

    @property
    def exitcode(self) -> int | None:
        return self.process.exitcode

    def start(self) -> msg.Ready:
        """Launch it and wait until it is ready; on any failure it is made sure gone."""
        self.started = True
        try:
            self.process.start()
            ready = self.receive(msg.Ready, START_TIMEOUT)
        except BaseException:
            self.end()
            raise
        self.ready = True
        return ready

    def receive(self, kind: type[Message], timeout: float) -> Message:
        """Wait for a message of `kind`, handling the others; LiveError when the process dies or times out."""
        deadline = time.monotonic() + timeout
        while True:
            message = self.poll(POLL)
            if isinstance(message, kind):
                return message
            if message is None and time.monotonic() > deadline:
                raise LiveError(f"the learning process (pid {self.pid}) sent no '{kind.__name__.lower()}' within "
                                f"{timeout:.0f} s although it is alive; it was stopped")

    def poll(self, timeout: float) -> msg.FromLearner | None:
        """One message, handled; None when none came. Checks that the process lives."""
        try:
            message = self.from_learner.get(timeout=timeout) if timeout > 0 else self.from_learner.get_nowait()
        except queue.Empty:
            if not (self.process.is_alive() or self.report is not None):
                self._died()
            return None
        self._take(message)
        return message

    def send(self, message: msg.ToLearner) -> None:
        """Wait for room, a bounded time, while it reads (after its report it reads no more)."""
        deadline = time.monotonic() + STATE_TIMEOUT
        while self.report is None:
            try:
                self.to_learner.put(message, timeout=POLL)
                return
            except queue.Full:
                self.poll(0)  # also: raises if it died
                if time.monotonic() > deadline:
                    raise LiveError(f"the learning process (pid {self.pid}) took no message for "
                                    f"{STATE_TIMEOUT:.0f} s although it is alive; it was stopped") from None

    def offer(self, message: msg.ToLearner) -> bool:
        """Send without waiting; False when its queue is full."""
        try:
            self.to_learner.put_nowait(message)
        except queue.Full:
            return False
        return True

    def stop(self) -> None:
        """Ask it to finish, write model.pt and report; wait for the report, then for it to end."""
        if self.report is None:
            try:
                self.to_learner.put(msg.Stop(), timeout=STATE_TIMEOUT)
            except queue.Full:
                self.poll(0)
                raise LiveError(f"the learning process (pid {self.pid}) took no stop request for "
                                f"{STATE_TIMEOUT:.0f} s; it was stopped") from None
            self.receive(msg.Done, STOP_TIMEOUT)
        self.process.join(timeout=10.0)

    def end(self) -> None:
        """Make sure it is gone and no queue thread can block this process's exit."""
        if self.pid is not None:
            if self.process.is_alive():
                self.process.terminate()
                self.process.join(timeout=5.0)
            if self.process.is_alive():
                self.process.kill()
                self.process.join(timeout=5.0)
        for q in (self.to_learner, self.from_learner):
            q.cancel_join_thread()
            q.close()

    def _take(self, message: msg.FromLearner) -> None:
        if isinstance(message, msg.Failed):
            raise LiveError(f"the learning process (pid {self.pid}) failed: {message.error}") \
                from RemoteTraceback(message.traceback)
        if isinstance(message, msg.Done):
            self.report = message.report
        self.handle(message)

    def _died(self) -> None:
        """The process ended: fine if it reported, else a LiveError saying how it ended."""
        self.process.join(timeout=1.0)
        while self.report is None:  # its last words may have reached the pipe just before it ended
            try:
                self._take(self.from_learner.get_nowait())
            except queue.Empty:
                break
        if self.report is not None:
            return
        code = self.exitcode
        how = (f"was killed by {signal.Signals(-code).name}" if code is not None and code < 0
               else f"exited with status {code}" if code is not None else "is gone")
        hint = "" if self.ready else (
            " before it was ready (its own error is printed above; a script that starts a live run must do so "
            "under `if __name__ == '__main__':`, as multiprocessing's spawn requires)")
        raise LiveError(f"the learning process (pid {self.pid}) {how}{hint}")
