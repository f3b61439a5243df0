"""A pinhole world for the projective tests of a new obstacle (no simulator).

Seven known points (4 on a target plane at 0.5 m, 3 on an obstacle's plane at 0.2 m) and a new
square at 0.3 m, seen by a camera that turns and moves with 3 joints.
"""

import numpy as np

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
KNOWN = np.array([[-0.1, -0.1, 0.5], [0.1, -0.1, 0.5], [0.1, 0.1, 0.5], [-0.1, 0.1, 0.5],
                  [0.0, -0.05, 0.2], [0.04, -0.02, 0.2], [-0.03, -0.01, 0.2]])
NEW = np.array([[-0.02, 0.01, 0.3], [0.0, 0.01, 0.3], [0.0, 0.03, 0.3], [-0.02, 0.03, 0.3]])


def rot(axis, a):
    c, s = np.cos(a), np.sin(a)
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def image(q, pts):
    """Pixels (n, 2) of world points at joints q (3,): the camera turns and moves with q."""
    R = rot(1, 0.4 * q[0]) @ rot(0, 0.3 * q[1]) @ rot(2, 0.5 * q[2])
    C = 0.1 * np.array([q[0], q[1], 0.5 * q[2]])
    x = (pts - C) @ R @ K.T
    return x[:, :2] / x[:, 2:]
