"""The commands sent to the vehicle, as the estimator's model needs them: when each took effect."""

from __future__ import annotations

from collections import deque

import numpy as np


class CommandHistory:
    """Commands as the vehicle applies them, piecewise constant, so the estimator can use their
    exact time average: each from the time it was sent plus `delay_s`, the dead time between a
    command and the vehicle's response (the link, the autopilot's loops), identified in flight."""

    def __init__(self, delay_s: float = 0.0):
        # rates as a tuple of floats: mean() runs every tick, and numpy on 3-vectors costs more
        # than the arithmetic (the same operations in the same order: the same numbers)
        self._items: deque[tuple[float, float, tuple[float, float, float]]] = deque()
        self.delay_s = delay_s

    def append(self, t_s: float, thrust_norm: float, rates_frd_rad_s) -> None:
        rates = rates_frd_rad_s.tolist() if isinstance(rates_frd_rad_s, np.ndarray) else rates_frd_rad_s
        t_s += self.delay_s
        if self._items and t_s < self._items[-1][0]:  # a shorter delay than before: never back in time
            t_s = self._items[-1][0]
        self._items.append((t_s, thrust_norm, tuple(float(v) for v in rates)))

    def mean(self, t0_s: float, t1_s: float) -> tuple[float, tuple[float, float, float]]:
        """Time-average of (thrust_norm, rates) over [t0, t1]; drops what is older than t0."""
        items = self._items
        while len(items) > 1 and items[1][0] <= t0_s:
            items.popleft()
        if not items or t1_s <= t0_s:
            return (items[-1][1], items[-1][2]) if items else (0.0, (0.0, 0.0, 0.0))
        thrust, rx, ry, rz, total = 0.0, 0.0, 0.0, 0.0, 0.0
        last = len(items) - 1
        for i, (t, u, (wx, wy, wz)) in enumerate(items):
            start = max(t, t0_s) if i else t0_s
            end = items[i + 1][0] if i < last else t1_s
            span = min(end, t1_s) - start
            if span > 0:
                thrust += u * span
                rx, ry, rz = rx + wx * span, ry + wy * span, rz + wz * span
                total += span
        if total > 0:
            return thrust / total, (rx / total, ry / total, rz / total)
        return items[-1][1], items[-1][2]
