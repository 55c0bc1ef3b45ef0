"""Batched 2x2 linear algebra for the controllers: closed forms, cheaper than ``np.linalg`` on tiny matrices.

Every function takes a batch ``(n, 2, 2)`` of matrices and ``(n, 2)`` of vectors.
"""

from __future__ import annotations

import numpy as np


def mv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a @ v`` for ``a`` ``(n, 2, 2)`` and ``v`` ``(n, 2)``."""
    return np.einsum("nij,nj->ni", a, v)


def mtv(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a^T @ v``."""
    return np.einsum("nji,nj->ni", a, v)


def spd_solve(b: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``b^-1 v`` for symmetric positive-definite 2x2 ``b`` (the inertia ``B0``, never singular)."""
    det = b[:, 0, 0] * b[:, 1, 1] - b[:, 0, 1] * b[:, 1, 0]
    out = np.empty_like(v)
    out[:, 0] = (b[:, 1, 1] * v[:, 0] - b[:, 0, 1] * v[:, 1]) / det
    out[:, 1] = (b[:, 0, 0] * v[:, 1] - b[:, 1, 0] * v[:, 0]) / det
    return out


def smallest_singular_value(a: np.ndarray) -> np.ndarray:
    """``sigma_min`` of each 2x2 matrix in ``a`` ``(..., 2, 2)``, as ``|det| / sigma_max``."""
    a00, a01, a10, a11 = a[..., 0, 0], a[..., 0, 1], a[..., 1, 0], a[..., 1, 1]
    fro2 = a00 * a00 + a01 * a01 + a10 * a10 + a11 * a11
    det = a00 * a11 - a01 * a10
    sigma_max2 = 0.5 * (fro2 + np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0)))
    return np.abs(det) / np.sqrt(np.maximum(sigma_max2, 1e-300))


def damped_solve(j: np.ndarray, v: np.ndarray, threshold: float, max_damping: float) -> np.ndarray:
    """``J^-1 v``, damped near singularities: ``J^T (J J^T + lambda^2 I)^-1 v``, for ``j`` ``(n, 2, 2)``.

    The paper assumes ``J0`` never singular; on other scenarios it can be. The damping is zero
    while ``sigma_min(J) >= threshold`` -- the exact inverse, the paper's controller -- and
    grows smoothly to ``max_damping`` at a singularity, ``lambda^2 = max_damping^2 (1 -
    (sigma_min / threshold)^2)`` (Nakamura and Hanafusa's damped least squares with
    Chiaverini's schedule). The result stays finite and bounded by ``|v| / (2 lambda)``.
    Closed form for 2x2 (numpy's batched solvers cost more than the arithmetic on tiny matrices).
    """
    a, b, c, d = j[:, 0, 0], j[:, 0, 1], j[:, 1, 0], j[:, 1, 1]
    fro2 = a * a + b * b + c * c + d * d
    det = a * d - b * c
    sigma_max2 = 0.5 * (fro2 + np.sqrt(np.maximum(fro2 * fro2 - 4.0 * det * det, 0.0)))
    sigma_min2 = det * det / np.maximum(sigma_max2, 1e-300)
    lam2 = max_damping**2 * np.clip(1.0 - sigma_min2 / threshold**2, 0.0, 1.0)
    v0, v1 = v[:, 0], v[:, 1]
    # w = (J J^T + lambda^2 I)^-1 v, with det(J J^T + lambda^2 I) = det^2 + lambda^2 |J|_F^2 + lambda^4 > 0.
    p, r, q = a * a + b * b + lam2, a * c + b * d, c * c + d * d + lam2
    det_m = det * det + lam2 * (fro2 + lam2)
    w0, w1 = (q * v0 - r * v1) / det_m, (p * v1 - r * v0) / det_m
    out = np.empty_like(v)
    out[:, 0] = a * w0 + c * w1
    out[:, 1] = b * w0 + d * w1
    return out
