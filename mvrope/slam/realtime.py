"""Feeding frames at a recording's own rate, as a live camera would: a frame that arrives while the
consumer is still busy with an earlier one waits in a one-frame buffer, and a newer frame replaces
it (the older is dropped), so the consumer always takes the newest frame there is."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence


@dataclass(frozen=True)
class RealtimeReport:
    """fed / dropped : frame positions consumed / never consumed; wall_s : from the first frame's
    arrival to the end of the last one's processing; max_latency_s : the longest time from a fed
    frame's arrival to the end of its processing."""

    fed: tuple[int, ...]
    dropped: tuple[int, ...]
    wall_s: float
    max_latency_s: float

    @property
    def kept_up(self) -> bool:
        return not self.dropped


def feed_in_real_time(arrival_s: Sequence[float], process: Callable[[int], object],
                      clock: Callable[[], float] = time.perf_counter,
                      sleep: Callable[[float], None] = time.sleep) -> RealtimeReport:
    """Call ``process(n)`` for the frames a live consumer would get: frame n arrives at
    ``arrival_s[n]`` seconds (non-decreasing; e.g. its timestamp minus the first) after the start;
    when ``process`` returns, the newest frame that has arrived is taken next and the ones before
    it that were never taken are dropped; when none has arrived, it waits for the next."""
    times = list(arrival_s)
    if any(b < a for a, b in zip(times, times[1:])):
        raise ValueError("arrival times must not decrease")
    start = clock()
    fed, dropped, latency = [], [], 0.0
    n = 0
    while n < len(times):
        now = clock() - start
        if times[n] > now:
            sleep(times[n] - now)
            continue
        newest = n
        while newest + 1 < len(times) and times[newest + 1] <= now:
            newest += 1
        dropped.extend(range(n, newest))
        process(newest)
        fed.append(newest)
        latency = max(latency, clock() - start - times[newest])
        n = newest + 1
    return RealtimeReport(tuple(fed), tuple(dropped), clock() - start, latency)
