"""The simulator's 1 kHz inner loop, compiled: rigid body, ESC lag, rate loop, allocation and gyro.

Between two events Python has to see (an autopilot tick, a truth row or mocap frame due, a
touchdown, a re-orthonormalisation, the gyro's noise block used up) nothing from Python changes the
vehicle but the scenario's pushes, a pure function of time: `run` steps the whole stretch in one call.
In Python on floats a step cost ~12 µs, most of it the interpreter. The state lives in float64
arrays owned by the Python objects (Quadrotor, FlightController and its parts, Multicopter,
the world's scenario forces), laid out by the index constants below; the objects' properties read
them. Frames: world NED, body FRD, as in sim_bridge.dynamics.

The plain-float helpers here are also what the Python side calls (register_jitable): one
implementation of each formula. They live in this file, not beside their callers, because numba's
cache is keyed by the compiled function's own source file: a helper compiled in from another file
could change without numba noticing. The same holds for the constants.

The entry points carry their signatures: numba compiles them when this module is first imported
into its cache (`__pycache__`; `make`'s install step does it once) and refuses other types with a
TypeError instead of compiling again. tests/sim_bridge/test_sim_kernel.py flies them beside the
previous Python step (tests/sim_bridge/python_reference.py): the same numbers.
"""

from __future__ import annotations

import math

from numba import njit
from numba.extending import register_jitable

GRAVITY_M_S2 = 9.80665
# A touchdown's speed is taken up at most this hard (a landing gear's ~1 cm of travel at 0.7 m/s);
# within an accelerometer's range (PX4's simulated IMU: 16 g) whatever the sample rate.
GEAR_DECEL_M_S2 = 3.0 * GRAVITY_M_S2
# Rodrigues' formula keeps R orthonormal to rounding; re-orthonormalising now and then stops the
# rounding from accumulating over hours of simulated flight.
REORTHONORMALISE_EVERY_STEPS = 1000
I_FACTOR_RATE_RAD_S = math.radians(400.0)  # rate_control.cpp: the I gain fades with larger errors
MINIMUM_YAW_MARGIN = 0.15  # ControlAllocationSequentialDesaturation.hpp
WEAK_EFFECTIVENESS = 0.2  # an actuator this weak in a direction is not used to desaturate it
FLT_EPSILON = 1.1920929e-07
LIFTOFF_ALTITUDE_M = 0.05  # the scenario's "takeoff" time reference: armed and this high

_JIT = dict(cache=True, error_model="numpy")
_jitable = register_jitable(error_model="numpy")

# ---- Quadrotor: state (q) ------------------------------------------------------------------
P, V, A, R, W = 0, 3, 6, 9, 18  # position, velocity, acceleration NED; R row-major; body rates FRD
ROTOR, TARGET, SIGNALS = 21, 25, 29  # rotor speeds, their ESCs' steady speeds, the ESC signals
TAU, F_DRAG, F_GROUND, F_EXT, TAU_EXT = 33, 36, 39, 42, 45
T, STEPS, ROTOR_ANGLE, ON_GROUND, MOTORS_ON = 48, 49, 50, 51, 52
EVENTS = 53  # what the last step left for Python: TOUCHDOWN | REORTHONORMALISE
IMU_SUM, IMU_STEPS = 54, 60  # body rate and specific force summed since the last HIL IMU reading
QUAD_SIZE = 61
TOUCHDOWN, REORTHONORMALISE = 1, 2
# ---- Quadrotor: constants (qc) ---------------------------------------------------------------
# the rotor lags' gains, ct and ct-weighted roll/pitch/yaw arms (torque = arm x w^2), the rotor
# positions and |r|^2, drag coefficients, inertia, mass, idle speed and idle-to-full span
H, UP, DOWN, CT, ARM_ROLL, ARM_PITCH, ARM_YAW, RX, RY, RR = 0, 1, 2, 3, 4, 8, 12, 16, 20, 24
C_ROTOR_DRAG, C_BODY_DRAG, INERTIA, MASS, IDLE, SPAN = 28, 29, 32, 35, 36, 37
QUAD_CONSTANTS = 38

# ---- the gyro filter (AngularVelocityFilter) -------------------------------------------------
F_B0, F_B1, F_B2, F_A1, F_A2, F_ALPHA = 0, 1, 2, 3, 4, 5
FILTER_CONSTANTS = 6
F_STARTED, F_D1, F_D2, F_LAST, F_ACCEL = 0, 1, 4, 7, 10  # the biquads' delay elements -1, -2
FILTER_SIZE = 13
# ---- the rate PID (RateController) -----------------------------------------------------------
K_P, K_I, K_D, K_FF, K_INT_LIMIT, K_YAW_TAU = 0, 3, 6, 9, 12, 15
RATE_CONSTANTS = 16
S_INTEGRAL, S_YAW_TORQUE, S_SAT_POS, S_SAT_NEG = 0, 3, 4, 7
RATE_SIZE = 10
# ---- the allocator (ControlAllocator) --------------------------------------------------------
M_ROLL, M_PITCH, M_YAW, M_THRUST_Z, M_EFFECTIVENESS, M_SCALE = 0, 4, 8, 12, 16, 40  # EFFECTIVENESS 6 x 4
ALLOC_CONSTANTS = 46
A_SAT_POS, A_SAT_NEG = 0, 3
ALLOC_SIZE = 6
# ---- FlightController: its parts' arrays one after the other, and THR_MDL_FAC --------------------
FC_FILTER, FC_RATE, FC_ALLOC = 0, FILTER_CONSTANTS, FILTER_CONSTANTS + RATE_CONSTANTS
FC_THRUST_MODEL = FC_ALLOC + ALLOC_CONSTANTS
FC_CONSTANTS = FC_THRUST_MODEL + 1
FS_FILTER, FS_RATE, FS_ALLOC = 0, FILTER_SIZE, FILTER_SIZE + RATE_SIZE
FC_SIZE = FS_ALLOC + ALLOC_SIZE
# ---- Multicopter: the gyro schedule and the setpoint (m) ----------------------------------------
MC_PERIOD, MC_INDEX, MC_NEXT_SAMPLE, MC_LAST_SAMPLE = 0, 1, 2, 3  # LAST_SAMPLE NaN: none yet
MC_THRUST, MC_RATE_SP, MC_ARMED, MC_LANDED, MC_GYRO = 4, 5, 8, 9, 10  # ARMED 0: rate setpoint None
MC_SIZE = 13
# ---- the IMU's gyro (ic) ---------------------------------------------------------------------
G_BIAS, G_DENSITY, G_VIBRATION, G_INV_MAX_SPEED2 = 0, 3, 4, 7
GYRO_CONSTANTS = 8
# ---- the world: scenario and hand (w); pushes are rows (start, end, ramp, force 3, torque 3) ---
W_ARMED, W_ORIGIN, W_DELAY, W_MANUAL, W_FORCE, W_TORQUE = 0, 1, 2, 3, 6, 9  # ORIGIN NaN: not yet
W_PUSHES_FROM, W_PUSHES_TO, W_NEXT_TRUTH, W_NEXT_MOCAP = 12, 13, 14, 15  # NEXT_*: inf without a sink
WORLD_SIZE = 16


# ---- plain-float helpers, Python's and the kernel's ----------------------------------------------
@_jitable
def rotate_f(r, wx, wy, wz, dt_s):
    """R exp([w dt]x) on a row-major 3x3 as 9 floats (Rodrigues)."""
    angle_rad = math.sqrt(wx * wx + wy * wy + wz * wz) * dt_s
    if angle_rad < 1e-12:
        return r
    s = dt_s / angle_rad
    kx, ky, kz = wx * s, wy * s, wz * s
    sn, c1 = math.sin(angle_rad), 1.0 - math.cos(angle_rad)
    e00, e01, e02 = 1.0 - c1 * (ky * ky + kz * kz), -sn * kz + c1 * kx * ky, sn * ky + c1 * kx * kz
    e10, e11, e12 = sn * kz + c1 * kx * ky, 1.0 - c1 * (kx * kx + kz * kz), -sn * kx + c1 * ky * kz
    e20, e21, e22 = -sn * ky + c1 * kx * kz, sn * kx + c1 * ky * kz, 1.0 - c1 * (kx * kx + ky * ky)
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    return (
        r00 * e00 + r01 * e10 + r02 * e20, r00 * e01 + r01 * e11 + r02 * e21, r00 * e02 + r01 * e12 + r02 * e22,
        r10 * e00 + r11 * e10 + r12 * e20, r10 * e01 + r11 * e11 + r12 * e21, r10 * e02 + r11 * e12 + r12 * e22,
        r20 * e00 + r21 * e10 + r22 * e20, r20 * e01 + r21 * e11 + r22 * e21, r20 * e02 + r21 * e12 + r22 * e22,
    )  # fmt: skip


@_jitable
def thrust_model_signal(rel_thrust, factor):
    """The motor signal s with factor s^2 + (1 - factor) s = rel_thrust (PX4's THR_MDL_FAC inverse)."""
    if not (FLT_EPSILON < factor <= 1.0) or -FLT_EPSILON <= rel_thrust <= FLT_EPSILON:
        return rel_thrust
    b = 1.0 - factor
    half_b_over_a = b / (2.0 * factor)
    if rel_thrust > 0.0:
        return -half_b_over_a + math.sqrt(half_b_over_a * half_b_over_a + rel_thrust / factor)
    return half_b_over_a - math.sqrt(half_b_over_a * half_b_over_a - rel_thrust / factor)


@_jitable
def _sinc(x):
    return math.sin(x) / x if abs(x) > 1e-6 else 1.0


@_jitable
def vibration_f(a0, a1, a2, inv_max_speed2, rotor_angle_rad, rotor_speed_rad_s, dt_s):
    """The rotors' vibration of amplitudes (a0, a1, a2) at full speed, averaged over a sample's
    interval dt_s (sim_bridge.sensors.Imu): a once-per-revolution tone averaged over a window of
    angle φ = ω·dt is sinc(φ/2) of its amplitude at the window's middle angle."""
    level = rotor_speed_rad_s * rotor_speed_rad_s * inv_max_speed2
    half = 0.5 * rotor_speed_rad_s * dt_s  # half the angle turned through the interval
    middle = rotor_angle_rad - half
    once = level * _sinc(half)  # the once-per-revolution tone's share; z's blade pass turns twice as far
    return (
        a0 * once * math.sin(middle),
        a1 * once * math.cos(middle),
        a2 * level * _sinc(2.0 * half) * math.sin(2.0 * middle),
    )


@_jitable
def reading_f(x, y, z, bx, by, bz, noise_density, dt_s, n0, n1, n2, d0, d1, d2):
    """A triad's reading of the true (x, y, z) averaged over dt_s: + bias + white noise (standard
    normals n scaled to the interval) + disturbance d."""
    sigma = noise_density / math.sqrt(dt_s)
    return x + bx + sigma * n0 + d0, y + by + sigma * n1 + d1, z + bz + sigma * n2 + d2


@_jitable
def _clip01(s):
    return 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)


@_jitable
def _set_motors(q, c, s0, s1, s2, s3, armed):
    if not armed:
        q[MOTORS_ON] = 0.0
        for i in range(4):
            q[TARGET + i] = 0.0
        return
    s0, s1, s2, s3 = _clip01(s0), _clip01(s1), _clip01(s2), _clip01(s3)
    q[MOTORS_ON] = 1.0
    q[SIGNALS], q[SIGNALS + 1], q[SIGNALS + 2], q[SIGNALS + 3] = s0, s1, s2, s3
    idle, span = c[IDLE], c[SPAN]
    q[TARGET], q[TARGET + 1], q[TARGET + 2], q[TARGET + 3] = idle + span * s0, idle + span * s1, idle + span * s2, idle + span * s3


@_jitable
def _quad_step(q, c):
    """One fixed step of the rigid body (sim_bridge.dynamics' equations). A touchdown leaves R
    unlevelled and TOUCHDOWN in EVENTS, a due re-orthonormalisation REORTHONORMALISE: Python does
    those with scipy, rarely."""
    h, up, down, m = c[H], c[UP], c[DOWN], c[MASS]
    wx, wy, wz = q[W], q[W + 1], q[W + 2]

    # Rotors: each speed lags its ESC's steady speed, faster spinning up than down.
    w0, w1, w2, w3 = q[ROTOR], q[ROTOR + 1], q[ROTOR + 2], q[ROTOR + 3]
    t0, t1, t2, t3 = q[TARGET], q[TARGET + 1], q[TARGET + 2], q[TARGET + 3]
    w0 += (up if t0 > w0 else down) * (t0 - w0)
    w1 += (up if t1 > w1 else down) * (t1 - w1)
    w2 += (up if t2 > w2 else down) * (t2 - w2)
    w3 += (up if t3 > w3 else down) * (t3 - w3)
    q[ROTOR], q[ROTOR + 1], q[ROTOR + 2], q[ROTOR + 3] = w0, w1, w2, w3
    q0, q1, q2, q3 = w0 * w0, w1 * w1, w2 * w2, w3 * w3
    thrust_n = c[CT] * (q0 + q1 + q2 + q3)
    tau0 = c[ARM_ROLL] * q0 + c[ARM_ROLL + 1] * q1 + c[ARM_ROLL + 2] * q2 + c[ARM_ROLL + 3] * q3
    tau1 = c[ARM_PITCH] * q0 + c[ARM_PITCH + 1] * q1 + c[ARM_PITCH + 2] * q2 + c[ARM_PITCH + 3] * q3
    tau2 = c[ARM_YAW] * q0 + c[ARM_YAW + 1] * q1 + c[ARM_YAW + 2] * q2 + c[ARM_YAW + 3] * q3

    # Aerodynamics in the body frame (air at rest): rotor drag in each rotor's plane, where the
    # yaw rate adds w x r to the body's airspeed, and frame drag.
    r = (q[R], q[R + 1], q[R + 2], q[R + 3], q[R + 4], q[R + 5], q[R + 6], q[R + 7], q[R + 8])
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    vx, vy, vz = q[V], q[V + 1], q[V + 2]
    bx = r00 * vx + r10 * vy + r20 * vz
    by = r01 * vx + r11 * vy + r21 * vz
    bz = r02 * vx + r12 * vy + r22 * vz
    sum_w = w0 + w1 + w2 + w3
    q[ROTOR_ANGLE] += 0.25 * sum_w * h
    sum_wx = w0 * c[RX] + w1 * c[RX + 1] + w2 * c[RX + 2] + w3 * c[RX + 3]
    sum_wy = w0 * c[RY] + w1 * c[RY + 1] + w2 * c[RY + 2] + w3 * c[RY + 3]
    crd = c[C_ROTOR_DRAG]
    hx = -crd * (sum_w * bx - wz * sum_wy)
    hy = -crd * (sum_w * by + wz * sum_wx)
    tau2 -= crd * (by * sum_wx - bx * sum_wy + wz * (w0 * c[RR] + w1 * c[RR + 1] + w2 * c[RR + 2] + w3 * c[RR + 3]))
    q[TAU], q[TAU + 1], q[TAU + 2] = tau0, tau1, tau2
    speed = math.sqrt(vx * vx + vy * vy + vz * vz)
    fbx = hx - c[C_BODY_DRAG] * speed * bx
    fby = hy - c[C_BODY_DRAG + 1] * speed * by
    fbz = -c[C_BODY_DRAG + 2] * speed * bz
    dx = r00 * fbx + r01 * fby + r02 * fbz
    dy = r10 * fbx + r11 * fby + r12 * fbz
    dz = r20 * fbx + r21 * fby + r22 * fbz
    q[F_DRAG], q[F_DRAG + 1], q[F_DRAG + 2] = dx, dy, dz

    # Rotation: Euler's equation with the gyroscopic term w x I w.
    ixx, iyy, izz = c[INERTIA], c[INERTIA + 1], c[INERTIA + 2]
    ex, ey, ez = q[TAU_EXT], q[TAU_EXT + 1], q[TAU_EXT + 2]
    wx_new = wx + h * (tau0 + ex - (wy * izz * wz - wz * iyy * wy)) / ixx
    wy_new = wy + h * (tau1 + ey - (wz * ixx * wx - wx * izz * wz)) / iyy
    wz_new = wz + h * (tau2 + ez - (wx * iyy * wy - wy * ixx * wx)) / izz

    # Attitude first, so the thrust direction and the reported acceleration share one R.
    r_new = rotate_f(r, wx_new, wy_new, wz_new, h)

    # Translation: gravity, thrust along body -z, drag, external force.
    f = thrust_n
    ax = (-f * r_new[2] + q[F_EXT] + dx) / m
    ay = (-f * r_new[5] + q[F_EXT + 1] + dy) / m
    az = (-f * r_new[8] + q[F_EXT + 2] + dz) / m + GRAVITY_M_S2
    vz_new = vz + h * az
    px, py, pz = q[P], q[P + 1], q[P + 2]
    pz_new = pz + h * vz_new

    events = 0
    if pz_new >= 0.0 and vz_new >= 0.0:
        # On the floor and not lifting off: it holds the body at z = 0, level and not turning; the
        # landing gear and friction take up what is left of a touchdown's speed at up to
        # GEAR_DECEL_M_S2 (stopping it within one step would read as a 100 g spike in the IMU).
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        brake = GEAR_DECEL_M_S2 * h
        k = (speed - brake) / speed if speed > brake else 0.0
        v0, v1, v2 = vx * k, vy * k, vz * k
        a0, a1, a2 = (v0 - vx) / h, (v1 - vy) / h, (v2 - vz) / h
        q[A], q[A + 1], q[A + 2] = a0, a1, a2
        q[F_GROUND], q[F_GROUND + 1], q[F_GROUND + 2] = m * (a0 - ax), m * (a1 - ay), m * (a2 - az)
        q[P], q[P + 1], q[P + 2] = px + h * v0, py + h * v1, 0.0
        q[V], q[V + 1], q[V + 2] = v0, v1, v2
        q[W], q[W + 1], q[W + 2] = 0.0, 0.0, 0.0
        if q[ON_GROUND] == 0.0:  # touchdown (Python levels R); while resting R is already level and stays so
            for i in range(9):
                q[R + i] = r_new[i]
            events = TOUCHDOWN
        q[ON_GROUND] = 1.0
    else:
        vx_new, vy_new = vx + h * ax, vy + h * ay
        q[A], q[A + 1], q[A + 2] = ax, ay, az
        if q[ON_GROUND] != 0.0:
            q[F_GROUND], q[F_GROUND + 1], q[F_GROUND + 2] = 0.0, 0.0, 0.0
        q[P], q[P + 1], q[P + 2] = px + h * vx_new, py + h * vy_new, pz_new
        q[V], q[V + 1], q[V + 2] = vx_new, vy_new, vz_new
        q[W], q[W + 1], q[W + 2] = wx_new, wy_new, wz_new
        for i in range(9):
            q[R + i] = r_new[i]
        q[ON_GROUND] = 0.0

    steps = q[STEPS] + 1.0
    q[STEPS] = steps
    q[T] = steps * h
    if steps % REORTHONORMALISE_EVERY_STEPS == 0.0:
        events |= REORTHONORMALISE
    q[EVENTS] = events


@_jitable
def _specific_force(q):
    """R^T (a - g e3), body FRD: what an ideal accelerometer reads."""
    ax, ay, az = q[A], q[A + 1], q[A + 2] - GRAVITY_M_S2
    return (
        q[R] * ax + q[R + 3] * ay + q[R + 6] * az,
        q[R + 1] * ax + q[R + 4] * ay + q[R + 7] * az,
        q[R + 2] * ax + q[R + 5] * ay + q[R + 8] * az,
    )


@_jitable
def _filter_update(x, c, g0, g1, g2, dt_s):
    """PX4's gyro low-pass and the filtered rate's derivative (rate_control.AngularVelocityFilter)."""
    b0, b1, b2, a1, a2 = c[F_B0], c[F_B1], c[F_B2], c[F_A1], c[F_A2]
    if x[F_STARTED] == 0.0:  # PX4 resets the filters to the first sample (their steady state)
        k = 1.0 / (1.0 + a1 + a2)
        x[F_D1], x[F_D1 + 1], x[F_D1 + 2] = g0 * k, g1 * k, g2 * k
        x[F_D2], x[F_D2 + 1], x[F_D2 + 2] = g0 * k, g1 * k, g2 * k
        x[F_LAST], x[F_LAST + 1], x[F_LAST + 2] = g0, g1, g2
        x[F_STARTED] = 1.0
    p0, p1, p2 = x[F_D1], x[F_D1 + 1], x[F_D1 + 2]
    q0, q1, q2 = x[F_D2], x[F_D2 + 1], x[F_D2 + 2]
    n0 = g0 - p0 * a1 - q0 * a2
    n1 = g1 - p1 * a1 - q1 * a2
    n2 = g2 - p2 * a1 - q2 * a2
    y0 = n0 * b0 + p0 * b1 + q0 * b2
    y1 = n1 * b0 + p1 * b1 + q1 * b2
    y2 = n2 * b0 + p2 * b1 + q2 * b2
    x[F_D2], x[F_D2 + 1], x[F_D2 + 2] = p0, p1, p2
    x[F_D1], x[F_D1 + 1], x[F_D1 + 2] = n0, n1, n2
    l0, l1, l2 = x[F_LAST], x[F_LAST + 1], x[F_LAST + 2]
    x[F_LAST], x[F_LAST + 1], x[F_LAST + 2] = y0, y1, y2
    c0, c1, c2 = x[F_ACCEL], x[F_ACCEL + 1], x[F_ACCEL + 2]
    inv_dt, alpha = 1.0 / dt_s, c[F_ALPHA]
    c0 += alpha * ((y0 - l0) * inv_dt - c0)
    c1 += alpha * ((y1 - l1) * inv_dt - c1)
    c2 += alpha * ((y2 - l2) * inv_dt - c2)
    x[F_ACCEL], x[F_ACCEL + 1], x[F_ACCEL + 2] = c0, c1, c2
    return y0, y1, y2, c0, c1, c2


@_jitable
def _integrate(value, error, gain, limit, dt_s, saturated_up, saturated_down):
    """One axis of RateControl::updateIntegral: the new integrator state."""
    if saturated_up and error > 0.0:
        error = 0.0
    if saturated_down and error < 0.0:
        error = 0.0
    fade = error / I_FACTOR_RATE_RAD_S
    fade = 1.0 - fade * fade
    if fade < 0.0:
        fade = 0.0
    new = value + fade * gain * error * dt_s
    if not math.isfinite(new):  # PX4 keeps the old value then
        return value
    return -limit if new < -limit else (limit if new > limit else new)


@_jitable
def _rate_update(x, c, r0, r1, r2, a0, a1, a2, s0, s1, s2, dt_s, landed):
    """PX4's rate PID (rate_control.RateController): the normalized torque setpoint, body FRD."""
    dt_s = min(max(dt_s, 0.000125), 0.02)  # MulticopterRateControl's guard
    e0, e1, e2 = s0 - r0, s1 - r1, s2 - r2
    i0, i1, i2 = x[S_INTEGRAL], x[S_INTEGRAL + 1], x[S_INTEGRAL + 2]
    torque0 = c[K_P] * e0 + i0 - c[K_D] * a0 + c[K_FF] * s0
    torque1 = c[K_P + 1] * e1 + i1 - c[K_D + 1] * a1 + c[K_FF + 1] * s1
    torque2 = c[K_P + 2] * e2 + i2 - c[K_D + 2] * a2 + c[K_FF + 2] * s2
    if not landed:
        x[S_INTEGRAL] = _integrate(i0, e0, c[K_I], c[K_INT_LIMIT], dt_s, x[S_SAT_POS] != 0.0, x[S_SAT_NEG] != 0.0)
        x[S_INTEGRAL + 1] = _integrate(i1, e1, c[K_I + 1], c[K_INT_LIMIT + 1], dt_s, x[S_SAT_POS + 1] != 0.0, x[S_SAT_NEG + 1] != 0.0)
        x[S_INTEGRAL + 2] = _integrate(i2, e2, c[K_I + 2], c[K_INT_LIMIT + 2], dt_s, x[S_SAT_POS + 2] != 0.0, x[S_SAT_NEG + 2] != 0.0)
    # The yaw torque low-pass (rotor acceleration makes high-frequency yaw torque).
    yaw = x[S_YAW_TORQUE]
    yaw += dt_s / (c[K_YAW_TAU] + dt_s) * (torque2 - yaw)
    x[S_YAW_TORQUE] = yaw
    return torque0, torque1, yaw


@_jitable
def _desaturation_gain(act, c, direction, act_max):
    k_min = k_max = 0.0
    for i in range(4):
        d = c[direction + i]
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


@_jitable
def _desaturate(act, c, direction, act_max, increase_only):
    """Move `act` along the mix column at `direction` to bring it inside [0, act_max], twice (the second time half)."""
    gain = _desaturation_gain(act, c, direction, act_max)
    if increase_only and gain < 0.0:
        return act
    a0, a1, a2, a3 = act
    act = (a0 + gain * c[direction], a1 + gain * c[direction + 1], a2 + gain * c[direction + 2], a3 + gain * c[direction + 3])
    gain = 0.5 * _desaturation_gain(act, c, direction, act_max)
    a0, a1, a2, a3 = act
    return (a0 + gain * c[direction], a1 + gain * c[direction + 1], a2 + gain * c[direction + 2], a3 + gain * c[direction + 3])


@_jitable
def _flag(b):
    return 1.0 if b else 0.0


@_jitable
def _clip_unit(u):
    u = 0.0 if 0.0 > u else u  # as Python's min(max(u, 0.0), 1.0)
    return 1.0 if 1.0 < u else u


@_jitable
def _allocate(x, c, roll, pitch, yaw, thrust):
    """PX4's sequential desaturation (allocation.ControlAllocator): the four rotors' normalized
    thrust in [0, 1]; the saturation flags per torque axis in x."""
    tz = -thrust
    u0 = c[M_ROLL] * roll + c[M_PITCH] * pitch + c[M_THRUST_Z] * tz
    u1 = c[M_ROLL + 1] * roll + c[M_PITCH + 1] * pitch + c[M_THRUST_Z + 1] * tz
    u2 = c[M_ROLL + 2] * roll + c[M_PITCH + 2] * pitch + c[M_THRUST_Z + 2] * tz
    u3 = c[M_ROLL + 3] * roll + c[M_PITCH + 3] * pitch + c[M_THRUST_Z + 3] * tz
    v0, v1, v2, v3 = u0 + c[M_YAW] * yaw, u1 + c[M_YAW + 1] * yaw, u2 + c[M_YAW + 2] * yaw, u3 + c[M_YAW + 3] * yaw
    if (0.0 <= u0 <= 1.0 and 0.0 <= u1 <= 1.0 and 0.0 <= u2 <= 1.0 and 0.0 <= u3 <= 1.0
            and 0.0 <= v0 <= 1.0 and 0.0 <= v1 <= 1.0 and 0.0 <= v2 <= 1.0 and 0.0 <= v3 <= 1.0):  # fmt: skip
        # Nothing saturates: every desaturation gain below would be zero.
        for i in range(6):
            x[A_SAT_POS + i] = 0.0
        return v0, v1, v2, v3
    act = (u0, u1, u2, u3)
    act = _desaturate(act, c, M_THRUST_Z, 1.0, True)
    act = _desaturate(act, c, M_ROLL, 1.0, False)
    act = _desaturate(act, c, M_PITCH, 1.0, False)
    a0, a1, a2, a3 = act
    act = (a0 + c[M_YAW] * yaw, a1 + c[M_YAW + 1] * yaw, a2 + c[M_YAW + 2] * yaw, a3 + c[M_YAW + 3] * yaw)
    act = _desaturate(act, c, M_YAW, 1.0 + MINIMUM_YAW_MARGIN, False)
    act = _desaturate(act, c, M_THRUST_Z, 1.0, True)
    a0, a1, a2, a3 = _clip_unit(act[0]), _clip_unit(act[1]), _clip_unit(act[2]), _clip_unit(act[3])
    # What the rotors could not give, per torque axis (ControlAllocator's status).
    e = M_EFFECTIVENESS
    m0 = roll - (c[e] * a0 + c[e + 1] * a1 + c[e + 2] * a2 + c[e + 3] * a3) * c[M_SCALE]
    m1 = pitch - (c[e + 4] * a0 + c[e + 5] * a1 + c[e + 6] * a2 + c[e + 7] * a3) * c[M_SCALE + 1]
    m2 = yaw - (c[e + 8] * a0 + c[e + 9] * a1 + c[e + 10] * a2 + c[e + 11] * a3) * c[M_SCALE + 2]
    if m0 * m0 + m1 * m1 + m2 * m2 < 1e-6:  # torque_setpoint_achieved
        for i in range(6):
            x[A_SAT_POS + i] = 0.0
    else:
        x[A_SAT_POS], x[A_SAT_POS + 1], x[A_SAT_POS + 2] = _flag(m0 > FLT_EPSILON), _flag(m1 > FLT_EPSILON), _flag(m2 > FLT_EPSILON)
        x[A_SAT_NEG], x[A_SAT_NEG + 1], x[A_SAT_NEG + 2] = _flag(m0 < -FLT_EPSILON), _flag(m1 < -FLT_EPSILON), _flag(m2 < -FLT_EPSILON)
    return a0, a1, a2, a3


@_jitable
def _fc_update(x, c, g0, g1, g2, dt_s, thrust_norm, sp0, sp1, sp2, armed, landed):
    """FlightController.update: (motors on, four ESC signals); off when disarmed (the rate
    setpoint None: PX4 stops the motors and resets the integrator)."""
    fx = x[FS_FILTER:FS_FILTER + FILTER_SIZE]
    r0, r1, r2, a0, a1, a2 = _filter_update(fx, c[FC_FILTER:FC_FILTER + FILTER_CONSTANTS], g0, g1, g2, dt_s)
    rx = x[FS_RATE:FS_RATE + RATE_SIZE]
    if not armed:
        rx[S_INTEGRAL], rx[S_INTEGRAL + 1], rx[S_INTEGRAL + 2] = 0.0, 0.0, 0.0
        return False, 0.0, 0.0, 0.0, 0.0
    ax = x[FS_ALLOC:FS_ALLOC + ALLOC_SIZE]
    for i in range(6):  # the rate loop's anti-windup sees the allocator's last saturation
        rx[S_SAT_POS + i] = ax[A_SAT_POS + i]
    roll, pitch, yaw = _rate_update(rx, c[FC_RATE:FC_RATE + RATE_CONSTANTS], r0, r1, r2, a0, a1, a2, sp0, sp1, sp2, dt_s, landed)
    u0, u1, u2, u3 = _allocate(ax, c[FC_ALLOC:FC_ALLOC + ALLOC_CONSTANTS], roll, pitch, yaw, thrust_norm)
    k = c[FC_THRUST_MODEL]
    if k == 0.0:
        return True, u0, u1, u2, u3
    return True, thrust_model_signal(u0, k), thrust_model_signal(u1, k), thrust_model_signal(u2, k), thrust_model_signal(u3, k)


@_jitable
def _multicopter_step(q, qc, m, fc, fs, ic, noise, at):
    """Multicopter.step: the rate loop on the step a gyro sample is due, then the rigid body."""
    t_s = q[T]
    if t_s + 1e-9 >= m[MC_NEXT_SAMPLE]:
        last_s = m[MC_LAST_SAMPLE]
        dt_s = m[MC_PERIOD] if math.isnan(last_s) else t_s - last_s
        m[MC_LAST_SAMPLE] = t_s
        index = m[MC_INDEX] + 1.0
        m[MC_INDEX] = index
        m[MC_NEXT_SAMPLE] = index * m[MC_PERIOD]
        mean_speed = 0.25 * (q[ROTOR] + q[ROTOR + 1] + q[ROTOR + 2] + q[ROTOR + 3])
        d0, d1, d2 = vibration_f(ic[G_VIBRATION], ic[G_VIBRATION + 1], ic[G_VIBRATION + 2], ic[G_INV_MAX_SPEED2],
                                 q[ROTOR_ANGLE], mean_speed, dt_s)
        i = at[0]
        at[0] = i + 3
        g0, g1, g2 = reading_f(q[W], q[W + 1], q[W + 2], ic[G_BIAS], ic[G_BIAS + 1], ic[G_BIAS + 2], ic[G_DENSITY], dt_s,
                               noise[i], noise[i + 1], noise[i + 2], d0, d1, d2)
        m[MC_GYRO], m[MC_GYRO + 1], m[MC_GYRO + 2] = g0, g1, g2
        on, s0, s1, s2, s3 = _fc_update(fs, fc, g0, g1, g2, dt_s, m[MC_THRUST], m[MC_RATE_SP], m[MC_RATE_SP + 1],
                                        m[MC_RATE_SP + 2], m[MC_ARMED] != 0.0, m[MC_LANDED] != 0.0)
        _set_motors(q, qc, s0, s1, s2, s3, on)
    _quad_step(q, qc)


@_jitable
def _apply_external(q, w, pushes):
    """The scenario's pushes (Scenario.force_at's arithmetic) and the hand's force on the coming step."""
    t_s = q[T]
    origin_s = w[W_ORIGIN]
    # before the time reference (take-off): watch for it (ScenarioClock.update)
    if math.isnan(origin_s) and w[W_ARMED] != 0.0 and -q[P + 2] > LIFTOFF_ALTITUDE_M:
        origin_s = t_s
        w[W_ORIGIN] = t_s
    if pushes.shape[0] > 0:
        fx = fy = fz = tx = ty = tz = 0.0
        if not math.isnan(origin_s):
            ts = t_s - origin_s
            if w[W_DELAY] != 0.0:
                ts = ts - w[W_DELAY]
            if w[W_PUSHES_FROM] < ts < w[W_PUSHES_TO]:
                for k in range(pushes.shape[0]):
                    start, end, ramp = pushes[k, 0], pushes[k, 1], pushes[k, 2]
                    if ts <= start or ts >= end:
                        continue
                    wt = 1.0 if ramp <= 0.0 else min(1.0, (ts - start) / ramp, (end - ts) / ramp)
                    if wt > 0.0:
                        fx += wt * pushes[k, 3]
                        fy += wt * pushes[k, 4]
                        fz += wt * pushes[k, 5]
                        tx += wt * pushes[k, 6]
                        ty += wt * pushes[k, 7]
                        tz += wt * pushes[k, 8]
        w[W_FORCE], w[W_FORCE + 1], w[W_FORCE + 2] = fx + w[W_MANUAL], fy + w[W_MANUAL + 1], fz + w[W_MANUAL + 2]
        w[W_TORQUE], w[W_TORQUE + 1], w[W_TORQUE + 2] = tx, ty, tz
    else:
        w[W_FORCE], w[W_FORCE + 1], w[W_FORCE + 2] = w[W_MANUAL], w[W_MANUAL + 1], w[W_MANUAL + 2]
    for i in range(3):
        q[F_EXT + i] = w[W_FORCE + i]
        q[TAU_EXT + i] = w[W_TORQUE + i]


@_jitable
def _accumulate_imu(q):
    """The step's body rate and specific force into the HIL IMU's sums."""
    fx, fy, fz = _specific_force(q)
    q[IMU_SUM] += q[W]
    q[IMU_SUM + 1] += q[W + 1]
    q[IMU_SUM + 2] += q[W + 2]
    q[IMU_SUM + 3] += fx
    q[IMU_SUM + 4] += fy
    q[IMU_SUM + 5] += fz
    q[IMU_STEPS] += 1.0


# ---- entry points ------------------------------------------------------------------------------
_F8 = "f8[::1]"


@njit(f"void({_F8}, {_F8})", **_JIT)
def quad_step(q, qc):
    """Quadrotor.step."""
    _quad_step(q, qc)


@njit(f"void({_F8}, {_F8}, f8, f8, f8, f8, b1)", **_JIT)
def set_motors(q, qc, s0, s1, s2, s3, armed):
    """Quadrotor.set_motor_commands: the ESC signals clipped to [0, 1], their steady rotor speeds."""
    _set_motors(q, qc, s0, s1, s2, s3, armed)


@njit(f"UniTuple(f8, 6)({_F8}, {_F8}, f8, f8, f8, f8)", **_JIT)
def filter_update(x, c, g0, g1, g2, dt_s):
    """AngularVelocityFilter.update: (filtered rate, filtered angular acceleration), body FRD."""
    return _filter_update(x, c, g0, g1, g2, dt_s)


@njit(f"UniTuple(f8, 3)({_F8}, {_F8}, f8, f8, f8, f8, f8, f8, f8, f8, f8, f8, b1)", **_JIT)
def rate_update(x, c, r0, r1, r2, a0, a1, a2, s0, s1, s2, dt_s, landed):
    """RateController.update."""
    return _rate_update(x, c, r0, r1, r2, a0, a1, a2, s0, s1, s2, dt_s, landed)


@njit(f"UniTuple(f8, 4)({_F8}, {_F8}, f8, f8, f8, f8)", **_JIT)
def allocate(x, c, roll, pitch, yaw, thrust):
    """ControlAllocator.allocate."""
    return _allocate(x, c, roll, pitch, yaw, thrust)


@njit(f"Tuple((b1, f8, f8, f8, f8))({_F8}, {_F8}, f8, f8, f8, f8, f8, f8, f8, f8, b1, b1)", **_JIT)
def fc_update(x, c, g0, g1, g2, dt_s, thrust_norm, sp0, sp1, sp2, armed, landed):
    """FlightController.update."""
    return _fc_update(x, c, g0, g1, g2, dt_s, thrust_norm, sp0, sp1, sp2, armed, landed)


@njit(f"i8(i8, i8, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, i8[::1], {_F8}, f8[:, ::1])", **_JIT)
def run(n, every, q, qc, m, fc, fs, ic, noise, at, w, pushes):
    """Up to n steps of the world (scenario and hand, then the vehicle); returns how many were made.

    With a flight controller (m not empty) each step is Multicopter.step and the stretch ends
    before a step at a multiple of `every` steps (the autopilot's tick; the first step of the call
    may be one) or after the step that used up the gyro's noise block; without one (HIL: the
    motors come from outside) it is Quadrotor.step, the body rate and specific force summed for the
    IMU (after a step that left EVENTS the caller does that, with accumulate_imu, once it has
    finished the step). It ends after a step that left EVENTS or at which a truth row or a mocap
    frame is due."""
    controlled = m.shape[0] > 0
    for i in range(n):
        if i > 0 and every > 0 and q[STEPS] % every == 0.0:
            return i
        _apply_external(q, w, pushes)
        if controlled:
            _multicopter_step(q, qc, m, fc, fs, ic, noise, at)
        else:
            _quad_step(q, qc)
            if q[EVENTS] == 0.0:  # else after Python's part of the step (accumulate_imu)
                _accumulate_imu(q)
        t_s = q[T] + 1e-9
        if q[EVENTS] != 0.0 or t_s >= w[W_NEXT_TRUTH] or t_s >= w[W_NEXT_MOCAP] or (controlled and at[0] + 3 > noise.shape[0]):
            return i + 1
    return n


@njit(f"void({_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, {_F8}, i8[::1])", **_JIT)
def multicopter_step(q, qc, m, fc, fs, ic, noise, at):
    """Multicopter.step (the caller refills the noise block when it is used up)."""
    _multicopter_step(q, qc, m, fc, fs, ic, noise, at)


@njit(f"void({_F8})", **_JIT)
def accumulate_imu(q):
    """The HIL IMU's sums after a step that left EVENTS (see run)."""
    _accumulate_imu(q)
