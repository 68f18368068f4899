"""The flight controller's clock as seen from this computer's: offset and drift from TIMESYNC.

A camera driver stamps frames on the companion computer's clock (``CLOCK_MONOTONIC``, as V4L2
and most camera SDKs do); the flight controller stamps its IMU samples on its own. MAVLink
TIMESYNC measures one against the other: a request sent at our time ``ts1`` and answered at our
time ``t4`` with the FC's time ``tc1`` says the FC read ``tc1`` at about our ``(ts1 + t4) / 2``,
to within half the round trip ``t4 - ts1``. As MAVROS does, round trips much longer than the
usual are outliers (a delayed packet says nothing precise) and the rest are filtered: here a
least-squares line ``fc = local + offset + drift (local - t_ref)`` over the last ``window``
samples, so a clock that drifts (a crystal's 10-100 ppm) is followed, not lagged.

Pure: times are integers (ns) passed in; no clock is read here.
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["ClockSync"]

_OUTLIER_RTT = 3.0
"""A round trip more than this many times the window's median (and 1 ms over it) is rejected."""
_MIN_SLOP_NS = 1_000_000


class ClockSync:
    """The FC's clock estimated from TIMESYNC round trips (all times ns)."""

    def __init__(self, window: int = 64):
        self.window = window
        self.samples: deque[tuple[int, int, int]] = deque(maxlen=window)  # (our mid-point, FC - ours, round trip)
        self.rejected = 0
        self._fit: tuple[int, int, float] | None = None  # (t_ref ours, offset at t_ref, drift)

    def add(self, ts1_ns: int, tc1_ns: int, t4_ns: int) -> bool:
        """One answered request: sent at our ``ts1``, the FC's ``tc1``, received at our ``t4``.
        False (and not used) when the round trip is negative or an outlier."""
        rtt = t4_ns - ts1_ns
        if rtt < 0:
            self.rejected += 1
            return False
        if len(self.samples) >= 4:
            usual = float(np.median([s[2] for s in self.samples]))
            if rtt > _OUTLIER_RTT * usual + _MIN_SLOP_NS:
                self.rejected += 1
                return False
        mid = ts1_ns + rtt // 2
        self.samples.append((mid, tc1_ns - mid, rtt))
        self._refit()
        return True

    def _refit(self) -> None:
        rtts = np.array([s[2] for s in self.samples], dtype=float)
        keep = rtts <= _OUTLIER_RTT * np.median(rtts) + _MIN_SLOP_NS  # the first samples, before the rule could judge them
        kept = [s for s, k in zip(self.samples, keep) if k]
        mids = np.array([s[0] for s in kept], dtype=np.int64)
        diffs = np.array([s[1] for s in kept], dtype=np.int64)
        t_ref, d_ref = int(mids[-1]), int(diffs[-1])
        x = (mids - t_ref).astype(float)
        y = (diffs - d_ref).astype(float)
        if len(x) >= 3 and np.ptp(x) > 0:
            drift, intercept = np.polyfit(x, y, 1)
        else:
            drift, intercept = 0.0, float(y.mean())
        self._fit = (t_ref, d_ref + int(round(intercept)), float(drift))

    @property
    def ready(self) -> bool:
        """Whether any round trip has been measured."""
        return self._fit is not None

    def to_fc(self, local_ns: int) -> int | None:
        """Our time ``local_ns`` on the FC's clock (ns); None before the first round trip."""
        if self._fit is None:
            return None
        t_ref, offset, drift = self._fit
        return local_ns + offset + int(round(drift * (local_ns - t_ref)))

    @property
    def offset_ns(self) -> int | None:
        """FC minus ours (ns) at the newest sample."""
        return None if self._fit is None else self._fit[1]

    @property
    def drift_ppm(self) -> float | None:
        """How much faster the FC's clock runs than ours (parts per million)."""
        return None if self._fit is None else self._fit[2] * 1e6

    @property
    def round_trip_ns(self) -> int | None:
        """The median round trip of the window (ns): the estimate's uncertainty is about half of it."""
        return None if not self.samples else int(np.median([s[2] for s in self.samples]))
