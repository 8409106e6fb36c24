"""Waiting in tests for something another thread or process does."""

import time


def wait_for(condition, timeout: float, what: str):
    """Poll `condition()` every 0.1 s until it returns something true (returned); fail after `timeout` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
