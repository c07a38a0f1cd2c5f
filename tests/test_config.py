import subprocess
import sys

import pytest

from groundstation import config


def test_defaults_are_the_papers():
    cfg = config.load()
    assert cfg.admittance.mass_kg == (0.5, 0.5, 0.5)
    assert cfg.admittance.damping_ns_per_m == (0.5, 0.5, 0.5)
    assert cfg.admittance.stiffness_n_per_m == (0.0, 0.0, 0.0)
    assert cfg.switching.threshold_n == 0.3
    assert cfg.switching.dwell_s == 0.3


def test_user_file_overrides_only_what_it_names(tmp_path):
    f = tmp_path / "user.toml"
    f.write_text("[switching]\nthreshold_n = 0.5\n")
    cfg = config.load(f)
    assert cfg.switching.threshold_n == 0.5
    assert cfg.switching.dwell_s == 0.3
    assert cfg.admittance.mass_kg == (0.5, 0.5, 0.5)


@pytest.mark.parametrize("text, words", [
    ("[switching]\nthreshold = 0.5\n", ["[switching] threshold", "unknown key"]),
    ("[switchin]\nthreshold_n = 0.5\n", ["[switchin]", "unknown section"]),
    ("[switching]\nthreshold_n = 'high'\n", ["[switching] threshold_n", "expected a number"]),
    ("[switching]\nthreshold_n = -1.0\n", ["[switching] threshold_n", "must be > 0"]),
    ("[admittance]\nmass_kg = [0.5, 0.5]\n", ["[admittance] mass_kg", "3 numbers"]),
    ("[controller]\nfeedforward = 1\n", ["[controller] feedforward", "true or false"]),
    ("[controller]\nthrust_min = 0.95\n", ["thrust_min"]),
    ("[switching\n", ["not valid TOML"]),
])
def test_bad_config_is_one_line_naming_the_key(tmp_path, text, words):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(config.ConfigError) as err:
        config.load(f)
    msg = str(err.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_set_overrides_parse_values():
    cfg = config.load(overrides=["admittance.mass_kg=[0.3, 0.3, 0.3]", "mocap.kind=sim"])
    assert cfg.admittance.mass_kg == (0.3, 0.3, 0.3)


def test_cli_malformed_config_exits_nonzero_with_one_line_and_nothing_flies(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[admittance]\ndamping_ns_per_m = [0.5, 0.5, -2]\n")
    res = subprocess.run([sys.executable, "-m", "groundstation.cli", "demo", "--headless", "--config", str(f)],
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "[admittance] damping_ns_per_m" in lines[0]
    assert "sim-vehicle ready" not in res.stdout + res.stderr


def test_cli_missing_config_file(tmp_path):
    res = subprocess.run([sys.executable, "-m", "groundstation.cli", "daemon", "--config", str(tmp_path / "nope.toml")],
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 2
    assert "not found" in res.stderr and len(res.stderr.strip().splitlines()) == 1
