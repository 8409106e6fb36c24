"""Torch's thread count, set for a block or for a worker thread."""

from __future__ import annotations

from contextlib import contextmanager

import torch


@contextmanager
def torch_threads(n: int):
    """Run the block with n torch threads, then restore the count."""
    before = torch.get_num_threads()
    if before == n:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def one_torch_thread() -> None:
    """Initializer of a worker thread that runs torch ops. A new thread takes torch's thread
    count at its first op from what the process last set (the replay's training toggles
    it), so without this its count, and with it the last bits of what it computes, would
    vary from run to run."""
    torch.get_num_threads()  # that first-op initialisation, now
    torch.set_num_threads(1)
