"""Nominal geometry and limits of the paper's AGV: the defaults every package shares.

The AGV is 1.0 m long, 0.6 m wide and 0.8 m high, with two driven wheels on the
axle through ``base_link`` and two castors (paper Sec. 2.1). Values are defaults;
each node exposes them as parameters and the stack's YAML sets them once.
"""

from __future__ import annotations

import math

LENGTH_M = 1.0
WIDTH_M = 0.6
HEIGHT_M = 0.8

WHEEL_RADIUS_M = 0.1  # r in paper Eq. (1)
WHEEL_SEPARATION_M = 0.5  # 2·s in paper Eq. (1); s = half of it
MAX_WHEEL_SPEED_RAD_S = 12.0  # 1.2 m/s at the rim
MAX_WHEEL_ACCEL_RAD_S2 = 20.0  # 2.0 m/s² at the rim
MOTOR_TIME_CONSTANT_S = 0.05  # first-order lag of the wheel speed loop
ENCODER_TICKS_PER_REV = 4096

# 180° laser measurement system (LMS) at the front, looking forward.
LASER_MOUNT_X_M = 0.45
LASER_MOUNT_Y_M = 0.0
LASER_MOUNT_YAW_RAD = 0.0
LASER_FOV_RAD = math.pi
LASER_RESOLUTION_RAD = math.radians(0.5)  # 361 beams over 180°
LASER_RATE_HZ = 25.0
LASER_MIN_RANGE_M = 0.05
LASER_MAX_RANGE_M = 20.0
LASER_RANGE_SIGMA_M = 0.01

ROD_DIAMETER_M = 0.05  # landmarks: 5 cm metal rods (paper Sec. 3)
