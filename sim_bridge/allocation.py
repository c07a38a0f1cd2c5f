"""PX4's control allocation for a quadrotor, and its thrust-model inverse: torque + thrust -> ESC signals.

Read from PX4 (not copied): ActuatorEffectivenessRotors.cpp (each rotor's column of the
effectiveness matrix: moment ct (p x a) - ct KM a, thrust ct a, with the axis a = (0, 0, -1) body FRD,
so a rotor at (x, y) gives roll -ct y, pitch ct x and yaw ct KM), ControlAllocationPseudoInverse.cpp
(the pseudo-inverse, normalized: roll and pitch columns by one scale so that sqrt(|col|^2 / (n / 2)) = 1,
yaw by its largest entry, thrust by the mean magnitude; entries below 1e-3 zeroed), and
ControlAllocationSequentialDesaturation.cpp with MC_AIRMODE = 0 (PX4's default): mix roll, pitch
and thrust; desaturate by lowering thrust only, then by roll, then by pitch; add yaw and desaturate
it (with 15 % headroom above full), then lower thrust again; finally clip to [0, 1]. ct cancels in
the normalized mix, so CA_ROTORn_CT is not needed. The saturation left over is reported per axis,
as control_allocator_status does for the rate controller's anti-windup.

THR_MDL_FAC (src/lib/mixer_module/functions/FunctionMotors.hpp): PX4 models rel_thrust =
k s^2 + (1 - k) s and sends each motor the signal s that solves it for the allocated rel_thrust.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

MINIMUM_YAW_MARGIN = 0.15  # ControlAllocationSequentialDesaturation.hpp
WEAK_EFFECTIVENESS = 0.2  # an actuator this weak in a direction is not used to desaturate it
FLT_EPSILON = 1.1920929e-07
_NONE_SATURATED = (False, False, False)


def thrust_model_signal(rel_thrust: float, factor: float) -> float:
    """The motor signal s with factor s^2 + (1 - factor) s = rel_thrust (PX4's THR_MDL_FAC inverse)."""
    if not (FLT_EPSILON < factor <= 1.0) or -FLT_EPSILON <= rel_thrust <= FLT_EPSILON:
        return rel_thrust
    b = 1.0 - factor
    half_b_over_a = b / (2.0 * factor)
    if rel_thrust > 0.0:
        return -half_b_over_a + math.sqrt(half_b_over_a * half_b_over_a + rel_thrust / factor)
    return half_b_over_a - math.sqrt(half_b_over_a * half_b_over_a - rel_thrust / factor)


def effectiveness_matrix(rotor_x_m: Sequence[float], rotor_y_m: Sequence[float], rotor_km: Sequence[float]) -> np.ndarray:
    """6 x n: rows roll, pitch, yaw torque and thrust x, y, z (body FRD) per rotor, with ct = 1."""
    columns = [(-y, x, km, 0.0, 0.0, -1.0) for x, y, km in zip(rotor_x_m, rotor_y_m, rotor_km)]
    return np.array(columns, dtype=float).T


def normalized_mix(effectiveness: np.ndarray, normalize_rpy: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(n x 6 normalized pseudo-inverse, the 6 scales it was divided by), as PX4 makes them.

    `normalize_rpy`: PX4's setNormalizeRPY, which its multirotor effectiveness sets (the default
    here); without it only thrust is normalized (PX4's allocation unit tests use that)."""
    mix = np.linalg.pinv(effectiveness)
    scale = np.ones(6)
    if normalize_rpy:
        roll_n = int(np.sum(np.abs(mix[:, 0]) > 1e-3))
        pitch_n = int(np.sum(np.abs(mix[:, 1]) > 1e-3))
        roll = math.sqrt(float(mix[:, 0] @ mix[:, 0]) / (roll_n / 2.0)) if roll_n else 1.0
        pitch = math.sqrt(float(mix[:, 1] @ mix[:, 1]) / (pitch_n / 2.0)) if pitch_n else 1.0
        scale[0] = scale[1] = max(roll, pitch)
        scale[2] = float(mix[:, 2].max())
    for axis in (5, 4, 3):  # thrust z first: the others fall back on its scale
        magnitudes = np.abs(mix[:, axis])
        used = int(np.sum(magnitudes > FLT_EPSILON))
        scale[axis] = float(magnitudes.sum()) / used if used else scale[5]
    if scale[0] > FLT_EPSILON:
        mix[:, 0:2] /= scale[0]
    if scale[2] > FLT_EPSILON:
        mix[:, 2] /= scale[2]
    if scale[3] > FLT_EPSILON:
        mix[:, 3:6] /= scale[3:6]
    mix[np.abs(mix) < 1e-3] = 0.0
    return mix, scale


class ControlAllocator:
    """Normalized torque (body FRD) and collective thrust (0..1) -> four rotor thrusts (0..1).

    Raises ValueError for a geometry that cannot make roll, pitch and yaw torque independently.
    """

    def __init__(
        self, rotor_x_m: Sequence[float], rotor_y_m: Sequence[float], rotor_km: Sequence[float], normalize_rpy: bool = True
    ) -> None:
        b = effectiveness_matrix(rotor_x_m, rotor_y_m, rotor_km)
        # Nearly dependent rows (e.g. KMs equal to float32 rounding) would make a huge mix.
        singular = np.linalg.svd(b[[0, 1, 2, 5]], compute_uv=False)
        if singular[-1] < 1e-3 * singular[0]:
            raise ValueError("the rotors cannot make roll, pitch and yaw torque and thrust independently")
        mix, scale = normalized_mix(b, normalize_rpy)
        self._roll = tuple(float(v) for v in mix[:, 0])
        self._pitch = tuple(float(v) for v in mix[:, 1])
        self._yaw = tuple(float(v) for v in mix[:, 2])
        self._thrust_z = tuple(float(v) for v in mix[:, 5])  # PX4's thrust z is -thrust: these are < 0
        self._effectiveness = b
        self._scale = scale
        self.saturated_positive = self.saturated_negative = _NONE_SATURATED

    def allocate(self, roll: float, pitch: float, yaw: float, thrust: float) -> list[float]:
        """The four rotors' normalized thrust in [0, 1]; sets the saturation flags per torque axis."""
        tz = -thrust
        r0, r1, r2, r3 = self._roll
        p0, p1, p2, p3 = self._pitch
        y0, y1, y2, y3 = self._yaw
        t0, t1, t2, t3 = self._thrust_z
        u0 = r0 * roll + p0 * pitch + t0 * tz
        u1 = r1 * roll + p1 * pitch + t1 * tz
        u2 = r2 * roll + p2 * pitch + t2 * tz
        u3 = r3 * roll + p3 * pitch + t3 * tz
        v0, v1, v2, v3 = u0 + y0 * yaw, u1 + y1 * yaw, u2 + y2 * yaw, u3 + y3 * yaw
        if (0.0 <= u0 <= 1.0 and 0.0 <= u1 <= 1.0 and 0.0 <= u2 <= 1.0 and 0.0 <= u3 <= 1.0
                and 0.0 <= v0 <= 1.0 and 0.0 <= v1 <= 1.0 and 0.0 <= v2 <= 1.0 and 0.0 <= v3 <= 1.0):  # fmt: skip
            # Nothing saturates: every desaturation gain below would be zero.
            self.saturated_positive = self.saturated_negative = _NONE_SATURATED
            return [v0, v1, v2, v3]
        act = [u0, u1, u2, u3]
        mr, mp, my, mt = self._roll, self._pitch, self._yaw, self._thrust_z
        _desaturate(act, mt, 1.0, increase_only=True)
        _desaturate(act, mr, 1.0)
        _desaturate(act, mp, 1.0)
        for i in range(4):
            act[i] += my[i] * yaw
        _desaturate(act, my, 1.0 + MINIMUM_YAW_MARGIN)
        _desaturate(act, mt, 1.0, increase_only=True)
        act = [min(max(u, 0.0), 1.0) for u in act]
        self._saturation((roll, pitch, yaw, 0.0, 0.0, tz), act)
        return act

    def _saturation(self, control: tuple[float, ...], act: list[float]) -> None:
        """What the rotors could not give, per torque axis (ControlAllocator's status)."""
        allocated = (self._effectiveness @ np.array(act)) * self._scale
        missing = [control[i] - float(allocated[i]) for i in range(3)]
        if missing[0] ** 2 + missing[1] ** 2 + missing[2] ** 2 < 1e-6:  # torque_setpoint_achieved
            self.saturated_positive = self.saturated_negative = _NONE_SATURATED
            return
        self.saturated_positive = tuple(m > FLT_EPSILON for m in missing)
        self.saturated_negative = tuple(m < -FLT_EPSILON for m in missing)


def _desaturate(act: list[float], direction: Sequence[float], act_max: float, increase_only: bool = False) -> None:
    """Move `act` along `direction` to bring it inside [0, act_max], twice (the second time half)."""
    gain = _desaturation_gain(act, direction, act_max)
    if increase_only and gain < 0.0:
        return
    for i in range(4):
        act[i] += gain * direction[i]
    gain = 0.5 * _desaturation_gain(act, direction, act_max)
    for i in range(4):
        act[i] += gain * direction[i]


def _desaturation_gain(act: list[float], direction: Sequence[float], act_max: float) -> float:
    k_min = k_max = 0.0
    for i in range(4):
        d = direction[i]
        if abs(d) < WEAK_EFFECTIVENESS:
            continue
        u = act[i]
        if u < 0.0:
            k = -u / d
            k_min, k_max = min(k_min, k), max(k_max, k)
        if u > act_max:
            k = (act_max - u) / d
            k_min, k_max = min(k_min, k), max(k_max, k)
    return k_min + k_max
