"""A small progress bar for long jobs (rendering, training), on stderr.

On a terminal it redraws one line; in a log file it writes a line every ``every_s``
seconds, so logs of background jobs stay readable.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _duration(seconds: float) -> str:
    seconds = round(seconds)
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """``with Progress(total, "synth", unit="images") as bar: ... bar.update()``."""

    def __init__(
        self,
        total: int,
        desc: str,
        unit: str = "it",
        done: int = 0,
        stream: TextIO | None = None,
        every_s: float = 10.0,
        width: int = 30,
    ) -> None:
        self.total, self.desc, self.unit = int(total), desc, unit
        self.start_done = self.done = int(done)
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = every_s if not self.tty else 0.2
        self.width = width
        self.t0 = time.monotonic()
        self._last = -1e9
        self._drawn = None
        self._draw(force=True)

    @property
    def rate(self) -> float:
        """Items per second since this bar started (items done before it not counted)."""
        elapsed = time.monotonic() - self.t0
        return (self.done - self.start_done) / elapsed if elapsed > 0 else 0.0

    def update(self, n: int = 1) -> None:
        self.done += n
        self._draw(force=self.done >= self.total)

    def _draw(self, force: bool = False) -> None:
        now = time.monotonic()
        if (not force and now - self._last < self.every_s) or self._drawn == self.done:
            return
        self._last, self._drawn = now, self.done
        frac = self.done / self.total if self.total else 1.0
        filled = round(frac * self.width)
        rate = self.rate
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        eta_text = _duration(eta) if eta == eta else "?"
        line = (
            f"{self.desc} [{'#' * filled}{'.' * (self.width - filled)}] "
            f"{self.done}/{self.total} {self.unit}, {rate:.2f} {self.unit}/s, ETA {eta_text}"
        )
        if self.tty:
            self.stream.write("\r" + line.ljust(79))
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        self._draw(force=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
