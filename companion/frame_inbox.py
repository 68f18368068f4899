"""The camera's newest frames, handed from Zenoh's callback thread to the daemon's camera worker.

Zenoh's callback only copies the payload in here and returns, so nothing piles up in Zenoh's
buffers; the worker decodes and measures at its own pace. At most ``capacity`` payloads wait: a
new one beyond that pushes out the oldest (counted), as a real camera pipeline drops frames it
cannot keep up with rather than running late. In lockstep at most one frame is ever in flight (the
plant waits for the answer to the frame's step), so none is dropped there.
"""

from __future__ import annotations

import threading
from collections import deque

__all__ = ["FrameInbox"]


class FrameInbox:
    """A bounded, newest-wins queue of frame payloads (bytes)."""

    def __init__(self, capacity: int = 2):
        self._cond = threading.Condition()
        self._queue: deque[bytes] = deque()
        self.capacity = capacity
        self.dropped = 0
        self.closed = False

    def put(self, payload: bytes) -> None:
        with self._cond:
            if len(self._queue) >= self.capacity:
                self._queue.popleft()
                self.dropped += 1
            self._queue.append(payload)
            self._cond.notify()

    def get(self, timeout_s: float) -> bytes | None:
        """The oldest waiting payload, or None after ``timeout_s`` (or once closed)."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._queue or self.closed, timeout_s) or not self._queue:
                return None
            return self._queue.popleft()

    def close(self) -> None:
        with self._cond:
            self.closed = True
            self._queue.clear()
            self._cond.notify_all()
