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

from sim_bridge import kernel
from sim_bridge.kernel import FLT_EPSILON, thrust_model_signal  # noqa: F401  (compiled in there; callable here)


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
        # the mix's roll, pitch, yaw and thrust z columns (PX4's thrust z is -thrust: those are < 0),
        # the effectiveness row by row and the scales, for the kernel's allocate
        self._c = np.concatenate((mix[:, 0], mix[:, 1], mix[:, 2], mix[:, 5], b.ravel(), scale)).astype(float)
        self._x = np.zeros(kernel.ALLOC_SIZE)  # the saturation flags, positive then negative

    @property
    def saturated_positive(self) -> tuple[bool, bool, bool]:
        """Per torque axis: more of it could not be had (control_allocator_status)."""
        return tuple(bool(v) for v in self._x[kernel.A_SAT_POS:kernel.A_SAT_POS + 3])

    @property
    def saturated_negative(self) -> tuple[bool, bool, bool]:
        return tuple(bool(v) for v in self._x[kernel.A_SAT_NEG:kernel.A_SAT_NEG + 3])

    def allocate(self, roll: float, pitch: float, yaw: float, thrust: float) -> list[float]:
        """The four rotors' normalized thrust in [0, 1]; sets the saturation flags per torque axis."""
        return list(kernel.allocate(self._x, self._c, float(roll), float(pitch), float(yaw), float(thrust)))
