"""Linear interpolation of targets and gains between two 20 Hz policy actions (paper, section V).

A new action at control step t gives new targets (and, for variable impedance, new gains). Over the
``n`` physics substeps that follow, the controller sees ``x_k = x_prev + (k / n) (x_new - x_prev)``
for ``k = 1..n``: the last substep reaches the new value exactly. Orientations are interpolated
along the geodesic (slerp), ``R_k = exp((k / n) [e]x) R_prev`` with ``e = R_new (-) R_prev``.
The whole schedule is computed once per action, so the 500 Hz loop only indexes rows.
"""

from __future__ import annotations

import numpy as np

from vicesbook.control.operational import orientation_error


def fractions(n: int) -> np.ndarray:
    """Interpolation fractions ``k / n`` for the substeps ``k = 1..n``, shape (n,)."""
    return np.arange(1, n + 1, dtype=float) / n


def linear_schedule(start: np.ndarray, end: np.ndarray, n: int) -> np.ndarray:
    """Rows ``start + (k / n) (end - start)``, k = 1..n, shape (n, *start.shape)."""
    start = np.asarray(start, dtype=float)
    delta = np.asarray(end, dtype=float) - start
    alpha = fractions(n).reshape((n,) + (1,) * start.ndim)
    return start + alpha * delta


def quat_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternions (w x y z) of rotation vectors, batched over leading axes."""
    rotvec = np.asarray(rotvec, dtype=float)
    angle = np.linalg.norm(rotvec, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(half) / angle -> 1/2 as angle -> 0
    scale = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 1e-12, angle, 1.0), 0.5)
    return np.concatenate((np.cos(half), scale * rotvec), axis=-1)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of (w x y z) quaternions, batched (broadcasting)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack((
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ), axis=-1)


def rotate_quat(rotvec_world: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """``exp([rotvec]x) R``: apply a world-frame rotation vector to an orientation."""
    return quat_multiply(quat_from_rotvec(rotvec_world), quat)


def slerp_schedule(quat_start: np.ndarray, quat_end: np.ndarray, n: int) -> np.ndarray:
    """Geodesic interpolation, rows ``exp((k / n) e) R_start`` for k = 1..n, shape (n, 4)."""
    e = orientation_error(np.asarray(quat_end, float), np.asarray(quat_start, float))
    return rotate_quat(fractions(n)[:, None] * e, quat_start)
