"""Configuration: repository defaults, partial user overrides, one-line errors naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_bridge.params import SimConfigError, load_config, override


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "user.toml"
    path.write_text(text)
    return path


def test_defaults_are_the_realistic_sih_like_vehicle() -> None:
    c = load_config()
    assert c.vehicle.mass_kg == 1.0
    assert c.vehicle.inertia_kg_m2 == (0.025, 0.025, 0.030)
    assert c.vehicle.max_thrust_n == 20.0
    assert c.vehicle.thrust_efficiency == 0.97
    assert (c.vehicle.motor_time_constant_s, c.vehicle.rate_time_constant_s) == (0.02, 0.05)
    assert c.vehicle.gyro_bias_rad_s == (0.01, -0.008, 0.005)
    assert c.vehicle.physics_rate_hz == 1000.0
    assert (c.mocap.rate_hz, c.mocap.latency_s, c.mocap.address) == (100.0, 0.005, "127.0.0.1:15010")
    assert (c.mavlink.url, c.mavlink.sysid, c.mavlink.compid) == ("udpout:127.0.0.1:14540", 1, 1)
    assert c.telemetry.attitude_hz == 50.0 and c.telemetry.heartbeat_hz == 1.0
    assert (c.px4.MPC_THR_HOVER, c.px4.COM_OF_LOSS_T, c.px4.COM_OBL_RC_ACT, c.px4.COM_DISARM_LAND) == (0.5, 1.0, 4, 2.0)
    assert c.autopilot.land_speed_m_s == 0.5


def test_user_file_overrides_only_the_keys_it_names(tmp_path: Path) -> None:
    c = load_config(write(tmp_path, "[vehicle]\nmass_kg = 0.5\n[mocap]\nlatency_s = 0.02\n"))
    assert c.vehicle.mass_kg == 0.5
    assert c.mocap.latency_s == 0.02
    assert c.vehicle.max_thrust_n == 20.0 and c.mocap.rate_hz == 100.0 and c.px4.MPC_THR_HOVER == 0.5


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[vehicle]\nmas_kg = 1.0\n", "[vehicle] mas_kg: unknown key"),
        ("[vehicel]\nmass_kg = 1.0\n", "[vehicel]: unknown section"),
        ('[vehicle]\nmass_kg = "heavy"\n', "[vehicle] mass_kg: expected a number"),
        ("[vehicle]\nmass_kg = -1.0\n", "[vehicle] mass_kg: must be > 0.0"),
        ("[vehicle]\nphysics_rate_hz = 200\n", "[vehicle] physics_rate_hz: must be >= 500.0"),
        ("[vehicle]\ninertia_kg_m2 = [0.1, 0.1]\n", "[vehicle] inertia_kg_m2: expected a list of 3 numbers"),
        ("[mavlink]\nsysid = 1.5\n", "[mavlink] sysid: expected an integer"),
        ("[mavlink]\nsysid = 300\n", "[mavlink] sysid: must be <= 255"),
        ('[mavlink]\nurl = "tcp:1.2.3.4:5"\n', "[mavlink] url: expected udpin:HOST:PORT"),
        ('[mocap]\naddress = "localhost"\n', "[mocap] address: expected HOST:PORT"),
        ("[px4]\nCOM_OBL_RC_ACT = 7\n", "[px4] COM_OBL_RC_ACT: must be one of [4, 5]"),
        ("[px4]\nMPC_THR_HOVER = true\n", "[px4] MPC_THR_HOVER: expected a number"),
    ],
)
def test_bad_values_raise_one_line_naming_the_key(tmp_path: Path, text: str, expected: str) -> None:
    with pytest.raises(SimConfigError) as info:
        load_config(write(tmp_path, text))
    message = str(info.value)
    assert message.startswith(expected), message
    assert "\n" not in message


def test_missing_file_and_bad_toml_are_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(SimConfigError, match=r"^config file not found: .*nope\.toml$"):
        load_config(tmp_path / "nope.toml")
    with pytest.raises(SimConfigError, match="cannot read config") as info:
        load_config(write(tmp_path, "[vehicle\nmass_kg = 1"))
    assert "\n" not in str(info.value)


def test_override_validates_like_the_file() -> None:
    c = override(load_config(), "mavlink", "sysid", 7)
    assert c.mavlink.sysid == 7
    with pytest.raises(SimConfigError, match=r"^\[mavlink\] sysid: must be >= 1"):
        override(c, "mavlink", "sysid", 0)
