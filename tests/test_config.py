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
    ("[controller]\njerk_feedforward = 'maybe'\n", ["[controller] jerk_feedforward", "auto, on, off"]),
    ("[controller]\njerk_feedforward_filter_s = 0.0\n", ["[controller] jerk_feedforward_filter_s", "must be > 0"]),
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


def test_rate_time_constant_is_per_axis_and_an_old_single_number_means_all_three(tmp_path):
    assert config.load(overrides=["vehicle.rate_time_constant_s=[0.04, 0.05, 0.2]"]).vehicle.rate_time_constant_s == (0.04, 0.05, 0.2)
    f = tmp_path / "old.toml"
    f.write_text("[vehicle]\nrate_time_constant_s = 0.06\n")
    assert config.load(f).vehicle.rate_time_constant_s == (0.06, 0.06, 0.06)
    with pytest.raises(config.ConfigError, match="rate_time_constant_s"):
        config.load(overrides=["vehicle.rate_time_constant_s=0"])
    with pytest.raises(config.ConfigError, match=r"\[vehicle\] drag_ns_per_m"):
        config.load(overrides=["vehicle.drag_ns_per_m=[0.3, 0.3, -0.1]"])
    with pytest.raises(config.ConfigError, match="3 numbers"):  # only T2 takes one number for all axes
        config.load(overrides=["vehicle.drag_ns_per_m=0.3"])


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


FLEET = """
[[vehicles]]
sysid = 1
body_name = "quad1"
url = "udpin:0.0.0.0:14540"

[[vehicles]]
sysid = 7
body_name = "heavy"
url = "udpin:0.0.0.0:14547"
set = { "vehicle.mass_kg" = 1.6, "admittance.mass_kg" = [0.8, 0.8, 0.8] }
"""


def test_vehicles_list_gives_one_config_per_vehicle_with_its_overrides(tmp_path):
    f = tmp_path / "fleet.toml"
    f.write_text("[switching]\nthreshold_n = 0.4\n" + FLEET)
    one, heavy = config.load(f).fleet()
    assert (one.vehicle.sysid, one.mocap.body_name, one.link.url) == (1, "quad1", "udpin:0.0.0.0:14540")
    assert (heavy.vehicle.sysid, heavy.mocap.body_name, heavy.link.url) == (7, "heavy", "udpin:0.0.0.0:14547")
    assert heavy.vehicle.mass_kg == 1.6 and heavy.admittance.mass_kg == (0.8, 0.8, 0.8)
    assert one.vehicle.mass_kg == 1.0 and one.admittance.mass_kg == (0.5, 0.5, 0.5)
    assert one.switching.threshold_n == heavy.switching.threshold_n == 0.4  # the shared sections
    assert not one.vehicles and config.load().fleet() == [config.load()]
    # a --set (or a TUI edit) of the shared sections reaches every vehicle
    assert [c.switching.dwell_s for c in config.load(f).replace("switching", dwell_s=0.5).fleet()] == [0.5, 0.5]


@pytest.mark.parametrize("entry, words", [
    ('sysid = 2\nbody_name = "quad2"\nset = { "admittance.mass" = 1 }', ["[[vehicles]] #2 (sysid 2) set", "[admittance] mass"]),
    ('sysid = 2\nbody_name = "quad2"\nset = { "vehicle.mass_kg" = -1 }', ["[[vehicles]] #2 (sysid 2)", "[vehicle] mass_kg", "> 0"]),
    ('sysid = 1\nbody_name = "quad2"', ["[[vehicles]] #2", "sysid = 1", "vehicle #1"]),
    ('sysid = 2\nbody_name = "quad1"', ["[[vehicles]] #2", "body_name = 'quad1'"]),
    ('sysid = 2', ["[[vehicles]] #2", "body_name missing"]),
    ('sysid = 2\nbody_name = "quad2"\nspeed = 3', ["[[vehicles]] #2", "unknown key 'speed'"]),
    ('sysid = 2\nbody_name = "quad2"\nset = { "vehicle.sysid" = 3 }', ["[[vehicles]] #2 set", "keys of the entry itself"]),
    ('sysid = 300\nbody_name = "quad2"', ["[[vehicles]] #2", "[vehicle] sysid", "<= 255"]),
])
def test_bad_vehicle_entry_is_one_line_naming_it(tmp_path, entry, words):
    f = tmp_path / "fleet.toml"
    f.write_text('[[vehicles]]\nsysid = 1\nbody_name = "quad1"\n\n[[vehicles]]\n' + entry + "\n")
    with pytest.raises(config.ConfigError) as err:
        config.load(f)
    msg = str(err.value)
    assert "\n" not in msg and str(f) in msg
    for w in words:
        assert w in msg


def test_with_fleet_numbers_vehicles_like_the_simulated_fleet():
    cfgs = config.load(overrides=["link.url=udpin:127.0.0.1:24000"]).with_fleet(3).fleet()
    assert [(c.vehicle.sysid, c.mocap.body_name, c.link.url) for c in cfgs] == [
        (1, "quad1", "udpin:127.0.0.1:24000"), (2, "quad2", "udpin:127.0.0.1:24001"), (3, "quad3", "udpin:127.0.0.1:24002")]
    assert config.load().with_fleet(1) == config.load()
    with pytest.raises(config.ConfigError, match="beyond 65535"):
        config.load(overrides=["link.url=udpin:127.0.0.1:65530"]).with_fleet(10)
