"""Sim-time progress on stderr: a bar on a terminal, one plain line every few seconds in a log.

tqdm redraws its bar with carriage returns, which a log file or CI console
keeps as one ever-growing line; off a terminal :class:`Progress` prints
``progress: case1 12.0/30 sim s (40%), 1.31x real time`` lines instead.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO

from tqdm import tqdm

__all__ = ["Progress"]

LINE_EVERY_S = 5.0


class Progress:
    """``update(sim_s, total_s, rtf)`` as the run goes, ``close()`` at the end; ``unit``: what is
    counted (sim seconds; a sweep counts runs)."""

    def __init__(self, label: str, total_s: float, show: bool = True, stream: TextIO | None = None, unit: str = "sim s"):
        self.label, self.total_s, self.show, self.unit = label, total_s, show, unit
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty()
        self._digits = 0 if unit == "runs" else 1  # runs are whole
        self.bar = tqdm(total=total_s, unit=unit, file=self.stream, disable=not (show and self.tty), mininterval=0.2,
                        bar_format="{l_bar}{bar}| {n:." + str(self._digits) + "f}/{total:.0f} " + unit + " [{elapsed}{postfix}]") if self.tty else None
        self._next_line = time.monotonic() + LINE_EVERY_S
        self.sim_s = 0.0

    def update(self, sim_s: float, total_s: float | None = None, rtf: float | None = None, note: str | None = None) -> None:
        """``note``: said after the speed (e.g. why a lockstep run is slow)."""
        self.total_s = total_s or self.total_s
        self.sim_s = min(sim_s, self.total_s)
        if not self.show:
            return
        if self.bar is not None:
            self.bar.total = self.total_s
            self.bar.update(self.sim_s - self.bar.n)
            if rtf is not None or note:
                speed = [f"{rtf:.2f}x real time"] if rtf is not None else []
                self.bar.set_postfix_str("; ".join(speed + ([note] if note else [])), refresh=False)
        elif time.monotonic() >= self._next_line:
            self._next_line = time.monotonic() + LINE_EVERY_S
            speed = (f", {rtf:.2f}x real time" if rtf is not None else "") + (f"; {note}" if note else "")
            share = 100.0 * self.sim_s / self.total_s if self.total_s else 0.0
            print(f"progress: {self.label} {self.sim_s:.{self._digits}f}/{self.total_s:g} {self.unit} ({share:.0f}%){speed}", file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
