"""Unit quaternions (x, y, z, w) one at a time, in plain Python floats, for per-tick work (the
Jacobian controller, the mocap resampler, the simulated mocap, the recorder's tip pose, a tip
pose message's conversion) where a scipy Rotation costs tens of microseconds per call.

The same conventions and results as scipy.spatial.transform.Rotation (within 1e-12):

    multiply(a, b)       a * b (apply b first), no renormalisation
    inverse(q)           q.inv()
    rotate(q, v)         q.apply(v)
    to_rotvec(q)         q.as_rotvec(): angle in [0, pi]
    from_rotvec(v)       Rotation.from_rotvec(v).as_quat(): w >= 0
    normalized(q)        Rotation.from_quat(q).as_quat()
    slerp(a, b, weight)  Slerp([0, 1], [a, b])(weight).as_quat(): the shorter arc
"""

import math

SMALL_ANGLE = 1e-3  # [rad] below it the series expansions replace angle / sin(angle / 2), as scipy does


def multiply(a, b):
    """The Hamilton product a * b (the rotation b, then a) as a tuple (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + bw * ax + ay * bz - az * by,
            aw * by + bw * ay + az * bx - ax * bz,
            aw * bz + bw * az + ax * by - ay * bx,
            aw * bw - ax * bx - ay * by - az * bz)


def inverse(q):
    """The inverse (x, y, z, w) of the unit quaternion q, as a tuple."""
    return -q[0], -q[1], -q[2], q[3]


def rotate(q, v):
    """The vector v (3,) rotated by the unit quaternion q, as a tuple."""
    x, y, z, w = q
    vx, vy, vz = v
    # t = 2 (u x v); v' = v + w t + u x t
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return (vx + w * tx + y * tz - z * ty, vy + w * ty + z * tx - x * tz, vz + w * tz + x * ty - y * tx)


def to_rotvec(q):
    """The rotation vector (3,) [rad] of the unit quaternion q, angle in [0, pi], as a tuple."""
    x, y, z, w = q
    # scipy's sign: w > 0, or for a half turn (w = 0) the first non-zero of x, y, z positive.
    if (w, x, y, z) < (0.0, 0.0, 0.0, 0.0):
        x, y, z, w = -x, -y, -z, -w
    angle = 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), w)
    if angle <= SMALL_ANGLE:
        scale = 2.0 + angle**2 / 12.0 + 7.0 * angle**4 / 2880.0
    else:
        scale = angle / math.sin(angle / 2.0)
    return scale * x, scale * y, scale * z


def from_rotvec(v):
    """The unit quaternion (x, y, z, w), w >= 0, of the rotation vector v (3,) [rad], as a tuple."""
    vx, vy, vz = v
    angle = math.sqrt(vx * vx + vy * vy + vz * vz)
    if angle <= SMALL_ANGLE:
        scale = 0.5 - angle**2 / 48.0 + angle**4 / 3840.0
    else:
        scale = math.sin(angle / 2.0) / angle
    return scale * vx, scale * vy, scale * vz, math.cos(angle / 2.0)


def normalized(q):
    """The quaternion q (4,) scaled to unit length, as a tuple."""
    x, y, z, w = q
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    return x / norm, y / norm, z / norm, w / norm


def slerp(a, b, weight):
    """The unit quaternion `weight` in [0, 1] of the way from a to b along the shorter arc, as a tuple."""
    step = to_rotvec(multiply(inverse(a), b))
    return multiply(a, from_rotvec((weight * step[0], weight * step[1], weight * step[2])))
