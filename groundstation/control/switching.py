"""The switching rule of Section IV-B.2: enter interaction mode when |f̂| stays above the threshold
for longer than the dwell time; leave it when |f̂| stays below for as long. Time is injected."""

from __future__ import annotations

from groundstation.config import SwitchingConfig


class SwitchingRule:
    def __init__(self, cfg: SwitchingConfig):
        self.cfg = cfg
        self.interacting = False
        self._since_s: float | None = None  # when |f̂| first crossed towards the other mode

    def set_params(self, cfg: SwitchingConfig) -> None:
        self.cfg = cfg

    def reset(self) -> None:
        self.interacting = False
        self._since_s = None

    @property
    def counting_entry(self) -> bool:
        """A crossing towards interaction is being timed (|f̂| above the threshold, dwell not over)."""
        return self._since_s is not None and not self.interacting

    def dwell_elapsed_s(self, t_s: float) -> float:
        """How long the crossing that may switch the mode has lasted (0 when none is running)."""
        return 0.0 if self._since_s is None else t_s - self._since_s

    def update(self, t_s: float, force_norm_n: float) -> bool:
        """Feed |f̂| at time t; returns whether the vehicle is in interaction mode."""
        crossing = (force_norm_n > self.cfg.threshold_n) != self.interacting
        if not crossing:
            self._since_s = None
        elif self._since_s is None:
            self._since_s = t_s
        if crossing and t_s - self._since_s >= self.cfg.dwell_s:
            self.interacting = not self.interacting
            self._since_s = None
        return self.interacting
