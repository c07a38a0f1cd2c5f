"""The IMU model (body FRD): bias, white-noise density, once-per-revolution vibration, independent streams."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.dynamics import GRAVITY_M_S2
from scipy.spatial.transform import Rotation

from sim_bridge.params import BaroParams, ImuParams, MagParams, load_config
from sim_bridge.sensors import Barometer, Imu, Magnetometer, NormalStream, isa_altitude_m, isa_pressure_hpa

QUIET = dict(gyro_vibration_rad_s=(0.0, 0.0, 0.0), accel_vibration_m_s2=(0.0, 0.0, 0.0))


def imu(**changes) -> Imu:
    params = load_config().imu
    return Imu(ImuParams(**{**params.__dict__, **changes}), max_rotor_speed_rad_s=1000.0)


def test_a_gyro_at_rest_reads_its_bias_with_the_noise_of_its_density_and_interval() -> None:
    sensor = imu(**QUIET)
    p = sensor.params
    for dt_s in (0.0025, 0.02):
        samples = np.array([sensor.read_gyro((0.0, 0.0, 0.0), 0.0, 0.0, dt_s) for _ in range(20000)])
        assert samples.mean(axis=0) == pytest.approx(p.gyro_bias_rad_s, abs=4 * p.gyro_noise_rad_s_per_sqrt_hz / math.sqrt(dt_s) / 100)
        assert samples.std(axis=0) == pytest.approx([p.gyro_noise_rad_s_per_sqrt_hz / math.sqrt(dt_s)] * 3, rel=0.03)


def test_an_accelerometer_at_rest_reads_minus_g_along_z_plus_its_bias() -> None:
    sensor = imu(**QUIET)
    p = sensor.params
    samples = np.array([sensor.read_accel((0.0, 0.0, -GRAVITY_M_S2), 0.0, 0.0, 0.005) for _ in range(20000)])
    expected = np.array(p.accel_bias_m_s2) + (0.0, 0.0, -GRAVITY_M_S2)
    assert samples.mean(axis=0) == pytest.approx(expected, abs=0.002)
    assert samples.std(axis=0) == pytest.approx([p.accel_noise_m_s2_per_sqrt_hz / math.sqrt(0.005)] * 3, rel=0.03)


def test_vibration_is_once_per_revolution_and_grows_with_rotor_speed_squared() -> None:
    sensor = imu(accel_noise_m_s2_per_sqrt_hz=0.0, accel_bias_m_s2=(0.0, 0.0, 0.0), accel_vibration_m_s2=(2.0, 2.0, 4.0))
    still = sensor.read_accel((0.0, 0.0, 0.0), 1.3, 0.0, 0.005)
    assert still == (0.0, 0.0, 0.0)  # rotors stopped: no vibration
    angles = np.linspace(0.0, 2.0 * math.pi, 400, endpoint=False)
    for speed, level in ((1000.0, 1.0), (500.0, 0.25)):
        shake = np.array([sensor.read_accel((0.0, 0.0, 0.0), a, speed, 1e-7) for a in angles])  # an instant
        assert np.abs(shake).max(axis=0) == pytest.approx([2.0 * level, 2.0 * level, 4.0 * level], rel=1e-3)
        assert shake[:, 0] == pytest.approx(2.0 * level * np.sin(angles), abs=1e-3)  # x with the rotor angle
        assert shake[:, 2] == pytest.approx(4.0 * level * np.sin(2.0 * angles), abs=1e-3)  # z at the blade pass


@pytest.mark.parametrize("speed_rad_s", [300.0, 575.0, 1634.0])
def test_a_sample_is_the_vibration_averaged_over_its_interval(speed_rad_s: float) -> None:
    """What PX4's IMU integration does to the rotors' tone: the sample equals the mean of the
    instantaneous vibration over the interval the rotors turned through before it."""
    sensor = imu(accel_noise_m_s2_per_sqrt_hz=0.0, accel_bias_m_s2=(0.0, 0.0, 0.0), accel_vibration_m_s2=(2.0, 2.0, 4.0))
    dt_s = 0.005
    for angle in (0.0, 0.7, 2.9):
        averaged = sensor.read_accel((0.0, 0.0, 0.0), angle, speed_rad_s, dt_s)
        earlier = angle - speed_rad_s * np.linspace(0.0, dt_s, 20001)
        instants = np.array([sensor.read_accel((0.0, 0.0, 0.0), a, speed_rad_s, 1e-9) for a in earlier[::50]])
        assert averaged == pytest.approx(instants.mean(axis=0), abs=0.01 * 2.0 * (speed_rad_s / 1000.0) ** 2)
    # a tone near the interval's own rate is mostly gone; a slow one is kept
    peak = max(abs(sensor.read_accel((0.0, 0.0, 0.0), a, speed_rad_s, dt_s)[0]) for a in np.linspace(0, 6.3, 200))
    half = 0.5 * speed_rad_s * dt_s
    assert peak == pytest.approx(2.0 * (speed_rad_s / 1000.0) ** 2 * abs(math.sin(half) / half), rel=1e-3)


def test_the_gyro_noise_does_not_depend_on_how_often_the_accelerometer_is_read() -> None:
    a, b = imu(**QUIET), imu(**QUIET)
    gyro_a = []
    gyro_b = []
    for k in range(500):
        gyro_a.append(a.read_gyro((0.1, 0.0, 0.0), 0.0, 0.0, 0.0025))
        if k % 3 == 0:
            b.read_accel((0.0, 0.0, -GRAVITY_M_S2), 0.0, 0.0, 0.005)
        gyro_b.append(b.read_gyro((0.1, 0.0, 0.0), 0.0, 0.0, 0.0025))
    assert gyro_a == gyro_b


def test_the_magnetometer_reads_the_world_field_in_the_body_frame_with_its_bias_and_noise() -> None:
    params = MagParams(field_ned_gauss=(0.215, 0.0, 0.429), bias_gauss=(0.01, -0.02, 0.0), noise_gauss_per_sqrt_hz=0.0004)
    mag = Magnetometer(params, NormalStream(7, 2))
    level = np.array([mag.read(np.eye(3).ravel().tolist(), 0.01) for _ in range(20000)])
    assert level.mean(axis=0) == pytest.approx([0.225, -0.02, 0.429], abs=2e-4)
    assert level.std(axis=0) == pytest.approx([0.0004 / math.sqrt(0.01)] * 3, rel=0.03)
    # yawed 90 deg right (nose east): magnetic north is on the body's left, -y FRD
    east = Rotation.from_euler("z", 90.0, degrees=True).as_matrix().ravel().tolist()
    quiet = Magnetometer(MagParams(params.field_ned_gauss, (0.0, 0.0, 0.0), 0.0), NormalStream(7, 2))
    assert quiet.read(east, 0.01) == pytest.approx((0.0, -0.215, 0.429), abs=1e-12)
    # with zero declination the field's horizontal part gives the true heading
    for yaw_deg in (-150.0, -30.0, 10.0, 95.0):
        r = Rotation.from_euler("z", yaw_deg, degrees=True)
        bx, by, _ = quiet.read(r.as_matrix().ravel().tolist(), 0.01)
        assert math.degrees(math.atan2(-by, bx)) == pytest.approx(yaw_deg, abs=1e-9)


def test_the_barometer_gives_the_isa_pressure_of_its_altitude_with_noise_and_a_slow_drift() -> None:
    assert isa_pressure_hpa(0.0) == pytest.approx(1013.25)
    assert isa_pressure_hpa(488.0) == pytest.approx(955.98, abs=0.01)  # the ISA table: 954.61 at 500 m, +0.114 per m below
    assert isa_altitude_m(isa_pressure_hpa(1234.5)) == pytest.approx(1234.5, abs=1e-6)
    baro = Barometer(BaroParams(488.0, 0.0016, 0.0), NormalStream(7, 3))
    ground = np.array([baro.read(0.0, 0.02) for _ in range(20000)])
    assert ground[:, 0].mean() == pytest.approx(isa_pressure_hpa(488.0), abs=1e-3)
    assert ground[:, 0].std() == pytest.approx(0.0016 / math.sqrt(0.02), rel=0.03)  # 0.0113 hPa: ~0.1 m
    assert ground[:, 1].std() == pytest.approx(0.1, rel=0.1)  # pressure_alt, m
    assert ground[0, 2] == pytest.approx(15.0 - 0.0065 * 488.0)  # ISA temperature, degC
    one_metre_up = Barometer(BaroParams(488.0, 0.0, 0.0), NormalStream(7, 3)).read(1.0, 0.02)
    rho_kg_m3 = isa_pressure_hpa(488.0) * 100.0 / (287.05 * (288.15 - 0.0065 * 488.0))  # p / (R T), dry air
    assert one_metre_up[0] - isa_pressure_hpa(488.0) == pytest.approx(-rho_kg_m3 * GRAVITY_M_S2 / 100.0, rel=1e-3)
    assert one_metre_up[1] == pytest.approx(489.0, abs=1e-6)
    # the drift: a random walk of the offset, sigma = density * sqrt(t), the same for every sample rate
    ends = []
    for seed in range(200):
        drifting = Barometer(BaroParams(488.0, 0.0, 0.002), NormalStream(seed, 3))
        for _ in range(3000):  # 60 s at 50 Hz
            drifting.read(0.0, 0.02)
        ends.append(drifting.drift_hpa)
    assert np.std(ends) == pytest.approx(0.002 * math.sqrt(60.0), rel=0.15)
