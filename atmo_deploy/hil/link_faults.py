"""Latency, jitter and packet loss on one direction of the MAVLink link (vehicle time)."""

from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import numpy as np

from atmo_deploy.hil.scenario import LinkFaults

T = TypeVar("T")


@dataclass(order=True)
class _Queued(Generic[T]):
    release_us: int
    sequence: int
    item: T = field(compare=False)


class FaultyChannel(Generic[T]):
    """Delays and drops items (packets) as a scenario's :class:`LinkFaults` says.

    Each item is dropped with probability ``loss``; a kept one is released ``latency`` plus a
    uniform ``[0, jitter]`` later, never before an item admitted earlier (no reordering).
    Without latency and jitter, kept items pass straight through.
    """

    def __init__(self, faults: LinkFaults, rng: np.random.Generator) -> None:
        self._faults = faults
        self._rng = rng
        self._queue: list[_Queued[T]] = []
        self._sequence = 0
        self._last_release_us = 0
        self.dropped = 0
        self.passed = 0

    @property
    def delays(self) -> bool:
        """True when items are held back (latency or jitter configured)."""
        return self._faults.latency_s > 0.0 or self._faults.jitter_s > 0.0

    def admit(self, item: T, now_us: int) -> T | None:
        """Offer ``item`` at vehicle time ``now_us``; returns it if it passes at once, else
        None (dropped, or queued for :meth:`due`)."""
        if self._faults.loss > 0.0 and self._rng.random() < self._faults.loss:
            self.dropped += 1
            return None
        if not self.delays:
            self.passed += 1
            return item
        delay = self._faults.latency_s + self._rng.uniform(0.0, self._faults.jitter_s)
        release = max(now_us + round(delay * 1e6), self._last_release_us)
        self._last_release_us = release
        heapq.heappush(self._queue, _Queued(release, self._sequence, item))
        self._sequence += 1
        return None

    def due(self, now_us: int) -> list[T]:
        """Items whose release time has come, in admission order."""
        out = []
        while self._queue and self._queue[0].release_us <= now_us:
            out.append(heapq.heappop(self._queue).item)
            self.passed += 1
        return out
