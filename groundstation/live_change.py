"""The one gate every parameter change of a flying vehicle passes (the control socket's `edit`).

The edit has already been through the config's own validation (`groundstation.tui.edit.parse` →
`Config.replace`: types and ranges, one line naming the key). `check_live_change` decides whether
the new config may replace the one in force while the vehicle flies; today that is only which
sections a running loop can take at once. The near-hover stability verdict of the new parameters belongs here as well,
so that no live change can bypass it.
"""

from __future__ import annotations

from groundstation.config import Config, ConfigError

LIVE_SECTIONS = ("admittance", "switching")  # what ControlLoop.set_admittance_params / set_switching_params take


def check_live_change(new: Config, changed: set[str]) -> None:
    """ConfigError (one line) if `new` (whose sections `changed` differ from the config in force) may
    not take effect in flight; None if it may."""
    fixed = sorted(changed - set(LIVE_SECTIONS))
    if fixed:
        live = ", ".join(f"[{s}]" for s in LIVE_SECTIONS)
        raise ConfigError(f"[{fixed[0]}] cannot change in flight (only {live} can)")
