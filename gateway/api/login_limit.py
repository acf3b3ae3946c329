"""How often a client may fail to log in: ``FAILURES`` per ``WINDOW_S``, per address.

The tokens are random 256-bit values, out of reach of guessing, so the limit is not what
keeps them safe; it keeps a script that loops on the login from filling the audit log
and the event ring, and makes such a script visible: its first refusal is audited, the
rest of its lockout is answered 429 without a line each. A successful login does not
count. Addresses are forgotten once their window has passed, and at most
``MAX_ADDRESSES`` are tracked (the oldest forgotten first), so the table stays small
whoever knocks.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict, deque
from collections.abc import Callable

FAILURES = 5
WINDOW_S = 60.0
MAX_ADDRESSES = 1024


class LoginLimit:
    def __init__(
        self,
        clock: Callable[[], float] = time.monotonic,
        failures: int = FAILURES,
        window_s: float = WINDOW_S,
    ) -> None:
        self.clock = clock
        self._failures = failures
        self._window_s = window_s
        self._seen: OrderedDict[str, deque[float]] = OrderedDict()

    def retry_after_s(self, address: str) -> float:
        """0 while ``address`` may try; else the seconds until it may (its oldest failure
        in the window leaves it)."""
        times = self._recent(address)
        if len(times) < self._failures:
            return 0.0
        return max(times[0] + self._window_s - self.clock(), 0.0)

    def failed(self, address: str) -> bool:
        """Count a failure; whether it was the one that locked ``address`` out."""
        times = self._recent(address)
        times.append(self.clock())
        self._seen[address] = times
        self._seen.move_to_end(address)
        while len(self._seen) > MAX_ADDRESSES:
            self._seen.popitem(last=False)
        return len(times) == self._failures

    def _recent(self, address: str) -> deque[float]:
        times = self._seen.get(address, deque())
        horizon = self.clock() - self._window_s
        while times and times[0] <= horizon:
            times.popleft()
        return times


def retry_header(seconds: float) -> dict[str, str]:
    """``Retry-After`` in whole seconds, rounded up (at least 1)."""
    return {"Retry-After": str(max(math.ceil(seconds), 1))}
