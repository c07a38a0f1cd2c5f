"""Configuration: repository defaults, partial user overrides, one-line errors naming the key."""

from __future__ import annotations

from pathlib import Path

import pytest

from sim_bridge.params import SimConfigError, load_config, override


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "user.toml"
    path.write_text(text)
    return path


def test_defaults_are_the_quad_airframe_with_px4s_own_parameters() -> None:
    c = load_config()
    assert (c.vehicle.airframe, c.vehicle.mass_kg, c.vehicle.physics_rate_hz) == ("quad", 1.08, 1000.0)
    assert c.vehicle.inertia_kg_m2 == (0.0118, 0.0124, 0.0221)
    assert c.vehicle.thrust_efficiency == 0.95
    assert c.imu.gyro_bias_rad_s == (0.008, -0.006, 0.004)
    assert (c.mocap.rate_hz, c.mocap.latency_s, c.mocap.address) == (100.0, 0.005, "127.0.0.1:15010")
    assert (c.mavlink.url, c.mavlink.sysid, c.mavlink.compid) == ("udpout:127.0.0.1:14540", 1, 1)
    assert c.telemetry.attitude_hz == 50.0 and c.telemetry.heartbeat_hz == 1.0 and c.telemetry.highres_imu_hz == 50.0
    assert (c.px4.MPC_THR_HOVER, c.px4.COM_OF_LOSS_T, c.px4.COM_OBL_RC_ACT, c.px4.COM_DISARM_LAND) == (0.5, 1.0, 4, 2.0)
    # PX4's defaults (mc_rate_control_params.c, motor_params.c), which the quad's firmware keeps
    assert (c.px4.MC_ROLLRATE_P, c.px4.MC_ROLLRATE_I, c.px4.MC_ROLLRATE_D, c.px4.MC_RR_INT_LIM) == (0.15, 0.2, 0.003, 0.3)
    assert (c.px4.MC_YAWRATE_P, c.px4.MC_YAWRATE_I, c.px4.MC_YAWRATE_D, c.px4.THR_MDL_FAC) == (0.2, 0.1, 0.0, 0.0)
    assert c.autopilot.land_speed_m_s == 0.5


def test_user_file_overrides_only_the_keys_it_names(tmp_path: Path) -> None:
    c = load_config(write(tmp_path, "[vehicle]\nmass_kg = 0.5\n[mocap]\nlatency_s = 0.02\n[px4]\nMC_ROLLRATE_P = 0.1\n"))
    assert c.vehicle.mass_kg == 0.5 and c.mocap.latency_s == 0.02 and c.px4.MC_ROLLRATE_P == 0.1
    assert c.vehicle.rotor_max_thrust_n == 7.6 and c.mocap.rate_hz == 100.0 and c.px4.MPC_THR_HOVER == 0.5


def test_the_airframe_comes_from_the_argument_then_the_user_file_then_the_defaults(tmp_path: Path) -> None:
    user = write(tmp_path, '[vehicle]\nairframe = "heavy"\n')
    assert load_config(user).vehicle.mass_kg == 2.05
    assert load_config(user, airframe="small").vehicle.mass_kg == 0.25
    iris = load_config(airframe="iris")
    assert (iris.vehicle.airframe, iris.px4.CA_ROTOR0_PY, iris.px4.IMU_GYRO_RATEMAX) == ("iris", 0.245, 250)
    # the user file still wins over the profile's keys
    user = write(tmp_path, '[vehicle]\nairframe = "heavy"\nmass_kg = 1.9\n[px4]\nMPC_THR_HOVER = 0.3\n')
    heavy = load_config(user)
    assert (heavy.vehicle.mass_kg, heavy.px4.MPC_THR_HOVER, heavy.px4.THR_MDL_FAC) == (1.9, 0.3, 0.5)


def test_the_airframe_is_chosen_when_loading_not_by_override() -> None:
    with pytest.raises(SimConfigError, match=r"^\[vehicle\] airframe: choose it with load_config"):
        override(load_config(), "vehicle", "airframe", "heavy")


def test_rules_across_keys(tmp_path: Path) -> None:
    with pytest.raises(SimConfigError, match=r"^\[vehicle\] rotor_idle_speed_rad_s: must be below rotor_max_speed_rad_s = 950.0, got 990.0$"):
        load_config(write(tmp_path, "[vehicle]\nrotor_idle_speed_rad_s = 990.0\n"))
    with pytest.raises(SimConfigError, match=r"^\[vehicle\] rotor_idle_speed_rad_s: must be below"):
        override(load_config(), "vehicle", "rotor_max_speed_rad_s", 100.0)
    # a lockstep step for PX4 SITL is a whole number of physics steps
    with pytest.raises(SimConfigError, match=r"^\[hil\] imu_rate_hz: must divide \[vehicle\] physics_rate_hz = 1000, got 300$"):
        override(load_config(), "hil", "imu_rate_hz", 300.0)
    assert override(load_config(), "hil", "imu_rate_hz", 500.0).hil.imu_rate_hz == 500.0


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
        ("[px4]\nIMU_GYRO_RATEMAX = 500\n", "[px4] IMU_GYRO_RATEMAX: must be one of [100, 250, 400, 800, 1000, 2000]"),
        ("[px4]\nCA_ROTOR_COUNT = 6\n", "[px4] CA_ROTOR_COUNT: must be one of [4]"),
        ('[vehicle]\nairframe = "octo"\n', "[vehicle] airframe: no such airframe 'octo'"),
        ("[imu]\naccel_bias_m_s2 = [0.1, 0.0]\n", "[imu] accel_bias_m_s2: expected a list of 3 numbers"),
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
