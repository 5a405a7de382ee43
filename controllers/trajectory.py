"""Quintic reference trajectories (paper Sec. IV-F): rest-to-rest moves sampled at dt.

``q(t) = q0 + (q1 - q0) * (10 s^3 - 15 s^4 + 6 s^5)`` with ``s = t / T`` is the unique quintic
with ``q(0) = q0``, ``q(T) = q1`` and zero velocity and acceleration at both ends. It is
monotone between q0 and q1, its peak speed is ``15/8 |q1 - q0| / T`` at ``t = T/2``.
Works per joint on vectors: q0, q1 [c] give q [K, c]. Units: rad (or any), s.
"""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["quintic", "quintic_via"]


def _samples(T: float, dt: float) -> int:
    """Number of intervals of a move of T seconds at dt (T must be a multiple of dt)."""
    if not (np.isfinite(T) and T > 0 and np.isfinite(dt) and dt > 0):
        raise ValueError(f"move time T and step dt must be positive and finite, got {T}, {dt}")
    n = round(T / dt)
    if n < 1 or abs(n * dt - T) > 1e-6 * T:
        raise ValueError(f"move time T = {T} s is not a whole number of steps dt = {dt} s")
    return n


def _endpoints(q0, q1) -> tuple[np.ndarray, np.ndarray]:
    a = np.atleast_1d(np.asarray(q0, dtype=float))
    b = np.atleast_1d(np.asarray(q1, dtype=float))
    if a.ndim != 1 or a.shape != b.shape:
        raise ValueError(
            f"q0 and q1 must be scalars or equal-length vectors, got {a.shape}, {b.shape}"
        )
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("q0 or q1 contains NaN or inf")
    return a, b


def quintic(q0, q1, T: float, dt: float, derivatives: bool = False) -> tuple[np.ndarray, ...]:
    """Rest-to-rest quintic move from q0 to q1 in T seconds, sampled every dt.

    Args:
        q0, q1: start and end positions, scalar or [c].
        T: move time [s], a whole number of steps dt.
        dt: sample period [s].
        derivatives: also return velocity and acceleration.

    Returns:
        ``(t, q)`` or ``(t, q, qd, qdd)``: t [K] from 0 to T (K = T/dt + 1), q [K, c],
        qd [K, c] per second, qdd [K, c] per second squared. ``q[0] == q0``, ``q[-1] == q1``.
    """
    a, b = _endpoints(q0, q1)
    n = _samples(T, dt)
    s = np.arange(n + 1) / n
    t = s * T
    delta = b - a
    shape = s**3 * (10.0 + s * (-15.0 + 6.0 * s))
    q = a + np.outer(shape, delta)
    q[-1] = b  # exact end point
    if not derivatives:
        return t, q
    qd = np.outer(30.0 * s**2 * (1.0 - s) ** 2, delta / T)
    qdd = np.outer(60.0 * s * (1.0 - s) * (1.0 - 2.0 * s), delta / T**2)
    return t, q, qd, qdd


def quintic_via(
    points: np.ndarray, segment_time: float, dt: float, derivatives: bool = False
) -> tuple[np.ndarray, ...]:
    """Quintic moves through via points [P, c], each ``segment_time`` s, stopping at each.

    Returns ``(t, q)`` or ``(t, q, qd, qdd)`` with K = (P - 1) * segment_time / dt + 1
    samples; the junction samples are not repeated and ``q`` passes exactly through every
    point with zero velocity and acceleration there.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim == 1:
        pts = pts[:, None]
    if pts.ndim != 2 or len(pts) < 2:
        raise ValueError(f"points must be shaped [P >= 2, c], got {np.shape(points)}")
    parts = [
        quintic(a, b, segment_time, dt, derivatives=True)[1:] for a, b in itertools.pairwise(pts)
    ]
    n = _samples(segment_time, dt)
    out = [np.vstack([p[i][:-1] for p in parts] + [parts[-1][i][-1:]]) for i in range(3)]
    t = np.arange((len(pts) - 1) * n + 1) * dt
    return (t, *out) if derivatives else (t, out[0])
