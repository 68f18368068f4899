"""The newest camera measurement, handed from the camera thread to the control thread.

The camera half of the daemon :meth:`~FeatureStore.put` s each frame's measurement (or why it was
rejected, counted and logged once); the FCU shell takes a :meth:`~FeatureStore.snapshot` per IMU
sample and, in lockstep, waits until an announced frame has been processed. Stamps are ns on the
frame's clock (the FC's, with ``clock.frame_stamps = "fcu"``).
"""

from __future__ import annotations

import threading

from companion.vision import PointMeasurement, Rejected
from ibvs_common.logs import OnceLog, reason_key

__all__ = ["FeatureStore"]


class FeatureStore:
    """The newest measurement from the camera thread, and which frame stamps have been processed."""

    def __init__(self, once: OnceLog):
        self._cond = threading.Condition()
        self.once = once
        self.latest: PointMeasurement | None = None
        self.last_rejected = False
        self.processed_stamp_ns = -1
        self.version = 0
        self.used = 0

    def put(self, result: PointMeasurement | Rejected) -> None:
        with self._cond:
            if isinstance(result, Rejected):
                self.last_rejected = True
                self.once(reason_key(result.reason, "frame_"), result.reason, "frame_rejected")
            else:
                self.latest, self.last_rejected = result, False
                self.used += 1
                self.version += 1
            self.processed_stamp_ns = max(self.processed_stamp_ns, result.stamp_ns)
            self._cond.notify_all()

    def bad_payload(self, reason: str) -> None:
        with self._cond:
            self.last_rejected = True
            self.once("frame_bad_payload", reason, "frame_rejected")

    def snapshot(self) -> tuple[PointMeasurement | None, bool, int]:
        with self._cond:
            return self.latest, self.last_rejected, self.version

    def wait_processed(self, stamp_ns: int, timeout_s: float) -> bool:
        """Wait until the frame stamped ``stamp_ns`` (or a later one) has been processed; False if
        it has not within ``timeout_s``."""
        if self.processed_stamp_ns >= stamp_ns:  # already: no lock needed to read one int
            return True
        with self._cond:
            return self._cond.wait_for(lambda: self.processed_stamp_ns >= stamp_ns, timeout_s)
