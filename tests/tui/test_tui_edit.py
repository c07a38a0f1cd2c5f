"""Run-time edits of M, D, K, threshold and dwell: parsed, then validated by the config itself."""

from __future__ import annotations

import pytest

from groundstation import config
from groundstation.config import ConfigError
from groundstation.tui import edit


@pytest.fixture(scope="module")
def cfg() -> config.Config:
    return config.load()


def test_the_line_starts_with_the_values_in_force_and_reads_back_unchanged(cfg):
    a, sw = cfg.admittance, cfg.switching
    text = edit.current_text(a.mass_kg, a.damping_ns_per_m, a.stiffness_n_per_m, sw.threshold_n, sw.dwell_s)
    assert text == "M=0.5,0.5,0.5 D=0.5,0.5,0.5 K=0,0,0 threshold=0.3 dwell=0.3"
    new, changed = edit.parse(cfg, text)
    assert new == cfg and changed == set()


@pytest.mark.parametrize(("line", "mass", "damping", "stiffness", "threshold", "dwell"), [
    ("M=0.8", (0.8, 0.8, 0.8), (0.5, 0.5, 0.5), (0.0, 0.0, 0.0), 0.3, 0.3),
    ("Mz=1.2 D.y=2", (0.5, 0.5, 1.2), (0.5, 2.0, 0.5), (0.0, 0.0, 0.0), 0.3, 0.3),
    ("K=[0, 0, 2]; threshold=0.4 dwell=0.5", (0.5, 0.5, 0.5), (0.5, 0.5, 0.5), (0.0, 0.0, 2.0), 0.4, 0.5),
    ("damping=1,1,3 thr=0.35", (0.5, 0.5, 0.5), (1.0, 1.0, 3.0), (0.0, 0.0, 0.0), 0.35, 0.3),
])
def test_assignments(cfg, line, mass, damping, stiffness, threshold, dwell):
    new, changed = edit.parse(cfg, line)
    a, s = new.admittance, new.switching
    assert (a.mass_kg, a.damping_ns_per_m, a.stiffness_n_per_m, s.threshold_n, s.dwell_s) == (
        mass, damping, stiffness, threshold, dwell)
    assert changed == {name for name, section in (("admittance", a), ("switching", s))
                       if section != getattr(cfg, name)}


@pytest.mark.parametrize(("line", "error"), [
    ("M=0", "[admittance] mass_kg = 0.0: must be > 0.0"),
    ("Dx=-1", "[admittance] damping_ns_per_m = -1.0: must be >= 0.0"),
    ("threshold=200", "[switching] threshold_n = 200.0: must be <= 100.0"),
    ("dwell=11", "[switching] dwell_s = 11.0: must be <= 10.0"),
    ("M=1,2", "M=1,2: expected 1 or 3 values (x, y, z)"),
    ("Dx=a", "Dx=a: 'a' is not a number"),
    ("M=nan", "M=nan: 'nan' must be finite"),
    ("foo=1", "unknown parameter 'foo'"),
    ("M 0.8", "cannot read 'M 0.8'"),
    ("", "nothing to change"),
])
def test_a_bad_edit_is_one_line_and_changes_nothing(cfg, line, error):
    with pytest.raises(ConfigError) as info:
        edit.parse(cfg, line)
    message = str(info.value)
    assert message.startswith(error) and "\n" not in message, message


def test_a_later_bad_assignment_rejects_the_whole_line(cfg):
    with pytest.raises(ConfigError):
        edit.parse(cfg, "M=0.8 threshold=-1")
