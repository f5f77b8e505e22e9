"""Rigid motions of the ground plane, SE(2), as (x, y, yaw) arrays.

A pose (x, y, yaw) of frame B in frame A maps B's points into A: p_A = R(yaw) p_B + (x, y).
"""

from __future__ import annotations

import numpy as np

IDENTITY = np.zeros(3)


def wrap(angle: np.ndarray | float) -> np.ndarray:
    """Angles into [-pi, pi)."""
    return (np.asarray(angle, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a then b: the pose of C in A from B in A (`a`) and C in B (`b`)."""
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], float(wrap(a[2] + b[2]))])


def inverse(a: np.ndarray) -> np.ndarray:
    """The pose of A in B from the pose of B in A."""
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], float(wrap(-a[2]))])


def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The pose of B in A from both in a common frame."""
    return compose(inverse(a), b)


def apply(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 2) points of frame B in frame A, `pose` being B in A."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    return np.stack([pose[0] + c * points[:, 0] - s * points[:, 1], pose[1] + s * points[:, 0] + c * points[:, 1]],
                    axis=1)


def interpolate(a: np.ndarray, b: np.ndarray, weight: float) -> np.ndarray:
    """The pose a fraction `weight` of the way from a to b (extrapolates beyond [0, 1]); the
    heading takes the short way round."""
    return np.array([a[0] + weight * (b[0] - a[0]), a[1] + weight * (b[1] - a[1]),
                     float(wrap(a[2] + weight * float(wrap(b[2] - a[2]))))])


def distance(pose: np.ndarray) -> float:
    return float(np.hypot(pose[0], pose[1]))

