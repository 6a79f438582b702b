"""Progress of a long command, wherever its stderr goes (CLI only).

The library reports progress as callbacks ``progress(stage, done, total)``; ``reporter(quiet)``
returns the one the commands pass in:

- stderr a terminal: rich bars, one per stage;
- stderr a file or pipe (``slam run > log.txt 2>&1``, CI): plain lines on stderr, one when a stage
  starts, one when it ends (with its seconds and rate), and while it runs a status line every
  ``STATUS_INTERVAL_S`` seconds (done / total, fps, and the session state when the caller passes
  one); a background ticker writes the status even while a stage reports nothing (training);
- ``--quiet``: nothing.

``SLAM_PROGRESS_INTERVAL_S`` overrides the status interval (seconds, > 0).

A stage starts at its first callback and ends when ``done`` reaches ``total`` (later callbacks
at the total are ignored; one below it starts the stage again); a stage still open when the
command finishes is ended then.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Optional, TextIO

STATUS_INTERVAL_S = 10.0  # a log line every 10 s: visible progress without flooding a CI log
INTERVAL_ENV = "SLAM_PROGRESS_INTERVAL_S"

Clock = Callable[[], float]


def status_interval() -> float:
    """Seconds between status lines: ``$SLAM_PROGRESS_INTERVAL_S`` or ``STATUS_INTERVAL_S``."""
    from slam.errors import ConfigError

    raw = os.environ.get(INTERVAL_ENV, "").strip()
    if not raw:
        return STATUS_INTERVAL_S
    try:
        value = float(raw)
    except ValueError:
        value = -1.0
    if not value > 0:
        raise ConfigError(f"{INTERVAL_ENV}={raw!r}: expected a number of seconds > 0")
    return value


@dataclass
class _Stage:
    name: str
    started: float  # clock time of the first callback
    done: int = 0
    total: int = 1
    done0: int = 0  # done at the first callback: the rate counts the work seen, not a resumed part
    last_status: float = 0.0
    state: Optional[str] = None
    ended: bool = False

    def rate(self, now: float) -> Optional[float]:
        dt = now - self.started
        if self.total <= 1 or dt <= 0 or self.done <= self.done0:
            return None
        return (self.done - self.done0) / dt


@dataclass
class LineProgress:
    """Start / status / end lines on ``stream``; ``clock`` and ``ticker=False`` let a test drive it."""

    stream: TextIO = field(default_factory=lambda: sys.stderr)
    interval: float = field(default_factory=status_interval)
    clock: Clock = time.monotonic
    ticker: bool = True

    def __post_init__(self) -> None:
        self._t0 = self.clock()
        self._stages: dict[str, _Stage] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None

    def __enter__(self) -> "LineProgress":
        if self.ticker:
            self._thread = threading.Thread(target=self._tick_loop, name="progress-status", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if exc_type is None:  # after an error the CLI's one-line message is the last word
            with self._lock:
                now = self.clock()
                for s in self._stages.values():
                    if not s.ended:
                        self._end(s, now)

    def __call__(self, stage: str, done: int, total: int, state: Optional[str] = None) -> None:
        with self._lock:
            now = self.clock()
            total = max(int(total), 1)
            s = self._stages.get(stage)
            if s is not None and s.ended and done >= total:
                return  # the closing callback repeated
            if s is None or s.ended:
                s = self._stages[stage] = _Stage(stage, now, int(done), total, int(done), now)
                self._write(now, "start", f"{stage} ({done}/{total})")
            s.done, s.total = int(done), total
            if state is not None:
                s.state = state
            if s.done >= s.total:
                self._end(s, now)
            self._status(now)

    def tick(self) -> None:
        """Write the status lines that are due (the ticker calls this; so does every callback)."""
        with self._lock:
            self._status(self.clock())

    # -- internals (called with the lock held) ---------------------------------------------------
    def _tick_loop(self) -> None:
        while not self._stop.wait(min(self.interval, 1.0)):
            self.tick()

    def _status(self, now: float) -> None:
        for s in self._stages.values():
            if s.ended or now - s.last_status < self.interval:
                continue
            s.last_status = now
            pct = 100.0 * s.done / s.total
            parts = [f"{s.done}/{s.total} ({pct:.0f}%)", f"{now - s.started:.1f} s"]
            r = s.rate(now)
            if r is not None:
                parts.append(f"{r:.2f} fps")
            if s.state is not None:
                parts.append(f"state {s.state}")
            self._write(now, "status", f"{s.name}: " + ", ".join(parts))

    def _end(self, s: _Stage, now: float) -> None:
        s.ended = True
        r = s.rate(now)
        rate = "" if r is None else f", {r:.2f} fps"
        self._write(now, "end", f"{s.name} ({s.done}/{s.total}) in {now - s.started:.1f} s{rate}")

    def _write(self, now: float, kind: str, text: str) -> None:
        self.stream.write(f"[{now - self._t0:8.1f} s] {kind:<6} {text}\n")
        self.stream.flush()


class RichProgress:
    """rich bars on stderr, one per stage."""

    def __init__(self, transient: bool = False) -> None:
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                   TimeRemainingColumn)

        self._p = Progress(TextColumn("{task.description:<28}"), BarColumn(), MofNCompleteColumn(),
                           TimeElapsedColumn(), TimeRemainingColumn(), console=Console(stderr=True), transient=transient)
        self._tasks: dict[str, int] = {}

    def __enter__(self) -> "RichProgress":
        self._p.start()
        return self

    def __exit__(self, *exc) -> None:
        self._p.stop()

    def __call__(self, stage: str, done: int, total: int, state: Optional[str] = None) -> None:
        desc = stage if state is None else f"{stage} [{state}]"
        if stage not in self._tasks:
            self._tasks[stage] = self._p.add_task(desc, total=max(total, 1))
        self._p.update(self._tasks[stage], completed=done, total=max(total, 1), description=desc)


class NullProgress:
    """``--quiet``: reports nothing."""

    def __enter__(self) -> "NullProgress":
        return self

    def __exit__(self, *exc) -> None:
        return None

    def __call__(self, stage: str, done: int, total: int, state: Optional[str] = None) -> None:
        return None


def reporter(quiet: bool = False, transient: bool = False) -> RichProgress | LineProgress | NullProgress:
    """The progress reporter for this process's stderr (a context manager and the callback)."""
    if quiet:
        return NullProgress()
    if getattr(sys.stderr, "isatty", lambda: False)():
        return RichProgress(transient)
    return LineProgress()
