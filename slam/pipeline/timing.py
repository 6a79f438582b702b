"""Wall time per stage of a session (metrics.json ``stage_seconds``, the report's time table)."""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager
from typing import Iterator


class StageClock:
    """Accumulates wall seconds and call counts per named stage: ``with clock("odometry"): ...``."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)

    @contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[stage] += time.perf_counter() - t0
            self.calls[stage] += 1

    def add(self, stage: str, seconds: float, calls: int = 1) -> None:
        self.seconds[stage] += float(seconds)
        self.calls[stage] += int(calls)

    def to_json(self) -> dict[str, dict[str, float]]:
        """stage -> {seconds, calls, ms_per_call}, slowest first."""
        return {k: {"seconds": round(v, 3), "calls": self.calls[k], "ms_per_call": round(1000 * v / max(self.calls[k], 1), 2)}
                for k, v in sorted(self.seconds.items(), key=lambda kv: -kv[1])}
