"""Wall time per stage of a session (metrics.json ``stage_seconds``, the report's time table)."""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager
from typing import Iterator


class StageClock:
    """Accumulates wall seconds, the calling thread's CPU seconds and call counts per named stage:
    ``with clock("odometry"): ...``. CPU well under wall means the stage waited (for a core, the
    GIL, or threads of a library, whose CPU the calling thread's clock does not see)."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.cpu: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            yield
        finally:
            self.seconds[stage] += time.perf_counter() - t0
            self.cpu[stage] += time.thread_time() - c0
            self.calls[stage] += 1

    def add(self, stage: str, seconds: float, calls: int = 1) -> None:
        self.seconds[stage] += float(seconds)
        self.calls[stage] += int(calls)

    def to_json(self) -> dict[str, dict[str, float]]:
        """stage -> {seconds, calls, ms_per_call[, thread_cpu_seconds]}, slowest first."""
        out = {}
        for k, v in sorted(self.seconds.items(), key=lambda kv: -kv[1]):
            out[k] = {"seconds": round(v, 3), "calls": self.calls[k], "ms_per_call": round(1000 * v / max(self.calls[k], 1), 2)}
            if k in self.cpu:  # stages timed with the clock (not added from outside)
                out[k]["thread_cpu_seconds"] = round(self.cpu[k], 3)
        return out
