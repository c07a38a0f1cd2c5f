"""The IMU model (body FRD): bias, white-noise density, once-per-revolution vibration, independent streams."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_bridge.dynamics import GRAVITY_M_S2
from sim_bridge.params import ImuParams, load_config
from sim_bridge.sensors import Imu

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
        shake = np.array([sensor.read_accel((0.0, 0.0, 0.0), a, speed, 0.005) for a in angles])
        assert np.abs(shake).max(axis=0) == pytest.approx([2.0 * level, 2.0 * level, 4.0 * level], rel=1e-3)
        assert shake[:, 0] == pytest.approx(2.0 * level * np.sin(angles))  # x with the rotor angle
        assert shake[:, 2] == pytest.approx(4.0 * level * np.sin(2.0 * angles))  # z at the blade pass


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
