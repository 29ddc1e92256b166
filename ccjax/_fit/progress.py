"""A one-line text progress bar (iterations, loss, RMS, ETA) that is silent when stderr is not a terminal."""

import math
import sys
import time

__all__ = ["Progress"]


class Progress:
    """A progress bar of `total` steps: `update(done, **figures)` redraws it, `close()` ends its line.

    **Arguments:**

    - `total`: the number of steps; `label`: the text before the bar.
    - `enabled`: draw at all (only when `stream` is a terminal, so logs and pipes get no control characters).
    - `stream`: where to draw (default `sys.stderr`); `force`: draw even when it is not a terminal (tests).
    - `width`: the bar's width in characters.
    """

    def __init__(self, total: int, label: str = "", *, enabled: bool = True, stream=None, force: bool = False,
                 width: int = 24):
        self.stream = stream if stream is not None else sys.stderr
        self.total = max(int(total), 1)
        self.label = label
        self.width = width
        isatty = getattr(self.stream, "isatty", lambda: False)
        self.enabled = bool(enabled) and (force or _safe_isatty(isatty))
        self.start = time.perf_counter()
        self._drawn = False

    def update(self, done: int, **figures) -> None:
        if not self.enabled:
            return
        self.stream.write("\r" + self.line(done, **figures))
        self.stream.flush()
        self._drawn = True

    def line(self, done: int, **figures) -> str:
        """The text of the bar after `done` of `total` steps."""
        done = min(max(int(done), 0), self.total)
        elapsed = time.perf_counter() - self.start
        filled = int(round(self.width * done / self.total))
        bar = "#" * filled + "-" * (self.width - filled)
        eta = elapsed / done * (self.total - done) if done else float("nan")
        parts = [f"{self.label} {done}/{self.total} [{bar}]"]
        for name, value in figures.items():
            parts.append(f"{name} {value:.3g}" if isinstance(value, float) else f"{name} {value}")
        parts.append(f"{_clock(elapsed)} elapsed, ETA {_clock(eta)}")
        return " ".join(parts)

    def close(self) -> None:
        if self.enabled and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
        self._drawn = False


def _safe_isatty(isatty) -> bool:
    try:
        return bool(isatty())
    except (ValueError, OSError):
        return False


def _clock(seconds: float) -> str:
    if math.isnan(seconds):  # no estimate yet
        return "?"
    seconds = int(round(seconds))
    minutes, seconds = divmod(seconds, 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}:{minutes:02d}:{seconds:02d}" if hours else f"{minutes:02d}:{seconds:02d}"
