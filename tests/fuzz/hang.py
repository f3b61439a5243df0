"""A guard for the fuzz tests: a call that does not return in time fails instead of hanging."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from typing import Any

HANG_S = 20.0


@contextlib.contextmanager
def no_hang(seconds: float = HANG_S) -> Iterator[None]:
    """Fail instead of hanging: raise in the main thread after ``seconds``."""

    def alarm(signum: int, frame: Any) -> None:
        raise TimeoutError(f"the call did not return within {seconds} s (a hang)")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
