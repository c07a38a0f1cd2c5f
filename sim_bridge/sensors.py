"""Onboard sensor models: what the vehicle's sensors measure of the true state (body FRD).

`Triad` is one 3-axis sensor: truth + a constant bias + white noise of a given density, plus whatever
disturbance the caller adds; `Imu` is a gyro (rad/s) and an accelerometer (m/s^2) on the airframe,
whose rotors shake them once per revolution. A sample stands for the average over its interval
`dt_s`, so white noise of density N (unit/sqrt(Hz)) has the standard deviation N / sqrt(dt_s): a
1 kHz sample is noisier than a 50 Hz one, as PX4's integrated IMU data is. `Magnetometer` (gauss)
and `Barometer` (hPa, the ISA troposphere) complete what PX4's HIL_SENSOR carries (sim_bridge.hil).

Pure and clock-injected; noise comes from numpy's generator in blocks, because the rate controller
samples the gyro at hundreds of Hz for every simulated vehicle (compiled: sim_bridge.kernel).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sim_bridge.kernel import reading_f, vibration_f
from sim_bridge.params import BaroParams, ImuParams, MagParams

NOISE_BLOCK = 3 * 512


class NormalStream:
    """Standard normal numbers from one seeded generator, drawn a block at a time.

    Each sensor has its own stream (seed, key), so how often one is read never changes another's
    noise: the gyro the rate controller flies on is the same whatever the telemetry streams.
    The compiled rate loop reads the block (`block`, at index `at[0]`) itself; `refill()` when used up.
    """

    def __init__(self, seed: int, key: int) -> None:
        self._rng = np.random.default_rng([seed, key])
        self.block = np.zeros(0)
        self.at = np.zeros(1, dtype=np.int64)

    def refill(self) -> None:
        """A new block if fewer than three numbers are left (the block's size is a multiple of 3)."""
        if self.at[0] + 3 > self.block.shape[0]:
            self.block = self._rng.standard_normal(NOISE_BLOCK)
            self.at[0] = 0

    def three(self) -> tuple[float, float, float]:
        self.refill()
        i = int(self.at[0])
        self.at[0] = i + 3
        n0, n1, n2 = self.block[i:i + 3].tolist()
        return n0, n1, n2


class Triad:
    """A 3-axis sensor: reading = truth + bias + white noise (density per sqrt(Hz)) + disturbance."""

    def __init__(self, bias: Sequence[float], noise_density_per_sqrt_hz: float, normals: NormalStream) -> None:
        self.bias = (float(bias[0]), float(bias[1]), float(bias[2]))
        self.noise_density = float(noise_density_per_sqrt_hz)
        self.normals = normals

    def measure(
        self, x: float, y: float, z: float, dt_s: float, disturbance: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> tuple[float, float, float]:
        """One reading of the true (x, y, z), averaged over dt_s seconds."""
        n0, n1, n2 = self.normals.three()
        bx, by, bz = self.bias
        d0, d1, d2 = disturbance
        return reading_f(x, y, z, bx, by, bz, self.noise_density, dt_s, n0, n1, n2, d0, d1, d2)


class Imu:
    """Gyro (rad/s) and accelerometer (m/s^2), body FRD, on an airframe with rotors up to max_rotor_speed.

    Vibration: the rotors' imbalance shakes the IMU once per revolution (x with sin, y with cos of
    the rotors' mean angle, z at twice the rate: the blade pass of two-bladed props), with the
    configured amplitudes at full speed scaled by (speed / max speed)^2, as an imbalance force is.
    A sample is the average over its interval, the vibration's too (PX4's VehicleIMU integrates the
    sensor over IMU_INTEG_RATE's 5 ms before HIGHRES_IMU carries it; its rate loop's gyro is low-pass
    filtered, of which the average over the loop's period is the simplest form): what is left of a
    tone faster than the interval is aliased, as a real IMU's is (sim_bridge.kernel.vibration_f).
    The rotor angle and mean speed come from the rigid body (Quadrotor.rotor_angle_rad).
    `gyro_constants` is the gyro for the compiled rate loop, which reads it on its own.
    """

    def __init__(self, params: ImuParams, max_rotor_speed_rad_s: float) -> None:
        self.params = params
        self.gyro = Triad(params.gyro_bias_rad_s, params.gyro_noise_rad_s_per_sqrt_hz, NormalStream(params.seed, 0))
        self.accel = Triad(params.accel_bias_m_s2, params.accel_noise_m_s2_per_sqrt_hz, NormalStream(params.seed, 1))
        self._inv_max_speed2 = 1.0 / max_rotor_speed_rad_s**2
        self.gyro_constants = np.array(
            (*self.gyro.bias, self.gyro.noise_density, *(float(v) for v in params.gyro_vibration_rad_s), self._inv_max_speed2)
        )

    def read_gyro(
        self, rate_frd_rad_s: Sequence[float], rotor_angle_rad: float, rotor_speed_rad_s: float, dt_s: float
    ) -> tuple[float, float, float]:
        """The gyro's body rates (FRD, rad/s), averaged over dt_s, with the rotors at their mean
        angle and speed (rad, rad/s)."""
        a = self.params.gyro_vibration_rad_s
        shake = vibration_f(a[0], a[1], a[2], self._inv_max_speed2, rotor_angle_rad, rotor_speed_rad_s, dt_s)
        return self.gyro.measure(rate_frd_rad_s[0], rate_frd_rad_s[1], rate_frd_rad_s[2], dt_s, shake)

    def read_accel(
        self, specific_force_frd_m_s2: Sequence[float], rotor_angle_rad: float, rotor_speed_rad_s: float, dt_s: float
    ) -> tuple[float, float, float]:
        """The accelerometer's specific force (FRD, m/s^2; -g along z at rest), averaged over dt_s."""
        a = self.params.accel_vibration_m_s2
        shake = vibration_f(a[0], a[1], a[2], self._inv_max_speed2, rotor_angle_rad, rotor_speed_rad_s, dt_s)
        f = specific_force_frd_m_s2
        return self.accel.measure(f[0], f[1], f[2], dt_s, shake)


class Magnetometer:
    """The earth's field in the body (FRD, gauss): R^T B_ned + a hard-iron bias + white noise.

    A constant world field (MagParams.field_ned_gauss): with zero declination, magnetic north is
    the world's x, so a heading from this agrees with the mocap frame's yaw.
    """

    def __init__(self, params: MagParams, normals: NormalStream) -> None:
        self.field_ned_gauss = tuple(float(v) for v in params.field_ned_gauss)
        self._triad = Triad(params.bias_gauss, params.noise_gauss_per_sqrt_hz, normals)

    def read(self, r_frd_to_ned: Sequence[float], dt_s: float) -> tuple[float, float, float]:
        """One reading (FRD, gauss) at the attitude R (body FRD -> world NED, 9 floats row-major)."""
        r = r_frd_to_ned
        bn, be, bd = self.field_ned_gauss
        return self._triad.measure(
            r[0] * bn + r[3] * be + r[6] * bd, r[1] * bn + r[4] * be + r[7] * bd, r[2] * bn + r[5] * be + r[8] * bd, dt_s
        )


# The ISA troposphere, as PX4 turns pressure back into altitude (SENS_BARO_QNH 1013.25 hPa).
SEA_LEVEL_HPA = 1013.25
SEA_LEVEL_K = 288.15
LAPSE_K_PER_M = 0.0065
ISA_EXPONENT = 5.25588  # g M / (R L)
KELVIN_TO_CELSIUS = -273.15


def isa_pressure_hpa(altitude_amsl_m: float) -> float:
    return SEA_LEVEL_HPA * (1.0 - LAPSE_K_PER_M * altitude_amsl_m / SEA_LEVEL_K) ** ISA_EXPONENT


def isa_altitude_m(pressure_hpa: float) -> float:
    return SEA_LEVEL_K / LAPSE_K_PER_M * (1.0 - (pressure_hpa / SEA_LEVEL_HPA) ** (1.0 / ISA_EXPONENT))


class Barometer:
    """Static pressure (hPa) at an altitude: the ISA troposphere + white noise + a slow drift (a
    random walk of the offset, as a real sensor's with temperature), and the ISA temperature."""

    def __init__(self, params: BaroParams, normals: NormalStream) -> None:
        self.params = params
        self._normals = normals
        self.drift_hpa = 0.0

    def read(self, height_m: float, dt_s: float) -> tuple[float, float, float]:
        """(abs_pressure hPa, pressure_alt m AMSL, temperature degC) at `height_m` above the floor,
        averaged over dt_s."""
        p = self.params
        n_noise, n_drift, _ = self._normals.three()
        self.drift_hpa += p.drift_hpa_per_sqrt_s * math.sqrt(dt_s) * n_drift
        altitude_m = p.ground_altitude_amsl_m + height_m
        pressure_hpa = isa_pressure_hpa(altitude_m) + self.drift_hpa + p.noise_hpa_per_sqrt_hz / math.sqrt(dt_s) * n_noise
        temperature_degc = SEA_LEVEL_K - LAPSE_K_PER_M * altitude_m + KELVIN_TO_CELSIUS
        return pressure_hpa, isa_altitude_m(pressure_hpa), temperature_degc
