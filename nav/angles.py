"""Angle helpers shared by the estimator, the SLAM, reference shaping and the controllers."""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np

from nav.jit import kernel

A = TypeVar("A", float, np.ndarray)

TWO_PI = 2.0 * math.pi


def wrap_angle(a: A) -> A:
    """Angle(s) wrapped to [-pi, pi) [rad]; a float stays a float, an array an array."""
    return (a + math.pi) % TWO_PI - math.pi


wrap_angle_f = kernel(wrap_angle)  # the compiled scalar form, for the numba kernels


def yaw_from_quaternion(q: np.ndarray) -> np.ndarray:
    """Z-Y-X yaw [rad] of (..., 4) world_from_body quaternions [x, y, z, w]; shape (...)
    (a float for one (4,) quaternion, computed in floats: the estimator's per-reading path)."""
    q = np.asarray(q, dtype=float)
    if q.shape == (4,):
        x, y, z, w = q.tolist()
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))  # type: ignore[return-value]
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
