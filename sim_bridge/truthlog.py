"""Ground-truth CSV log: one row per 10 ms of simulation, columns documented in docs/sim_bridge.md.

`t_mono_s` is `time.monotonic()` at the simulated instant: on Linux that clock is shared by all
processes, so rows line up with the ground station's own log without any clock exchange.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

from sim_bridge.simulation import TRUTH_COLUMNS

LOG_COLUMNS = ("t_mono_s", *TRUTH_COLUMNS)
FLUSH_PERIOD_S = 0.5
_INT_COLUMNS = frozenset({"armed", "custom_mode", "landed_state"})


class TruthLog:
    """Writes simulation truth rows (see simulation.TRUTH_COLUMNS) with t_mono_s in front."""

    def __init__(self, path: str | Path, mono_at_sim_zero_s: float) -> None:
        self._file = open(path, "w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._file)
        self._writer.writerow(LOG_COLUMNS)
        self._mono0_s = mono_at_sim_zero_s
        self._last_flush_s = time.monotonic()
        # One %-format for the whole row, as csv.writer would write these cells (numbers need no
        # quoting): %.9g keeps micrometres and micro-newtons while keeping the file about half the
        # size of repr; t_mono to the microsecond, t_sim to the millisecond; integer columns as ints.
        cells = ["%.6f", "%.3f"] + ["%d" if name in _INT_COLUMNS else "%.9g" for name in TRUTH_COLUMNS[1:]]
        self._format = ",".join(cells) + "\r\n"
        self.rows_written = 0

    def write(self, row: tuple[float, ...]) -> None:
        self.write_at(self._mono0_s + row[0], row)

    def write_at(self, t_mono_s: float, row: tuple[float, ...]) -> None:
        """A row stamped by the caller (a simulator whose clock is not the host's: PX4 SIH)."""
        self._file.write(self._format % (t_mono_s, *row))
        self.rows_written += 1
        now_s = time.monotonic()
        if now_s - self._last_flush_s >= FLUSH_PERIOD_S:
            self._file.flush()
            self._last_flush_s = now_s

    def close(self) -> None:
        self._file.close()
