"""Compiled inverse of the learned joint correction (numba; :mod:`torchik._numba`), for the calibrated robot's IK.

The same arithmetic as :meth:`torchik.calibration.residual.JointResidual.numpy_forward`, one reading at a time:
features (readings clipped to the measured box, sin and cos of revolute joints, scaled prismatic ones), the
normalized Gaussian responses and the affine local maps of the LMN.
"""

from __future__ import annotations

import math

import numpy as np

from torchik._numba import njit


@njit(cache=True, nogil=True)
def _correction(q, lower, upper, kind, weight, offset, offsets, slopes, scale, x, z, out):
    dof = q.shape[0]
    f = 0
    m = 0
    for j in range(dof):  # sines and cosines of the angular joints first, then the prismatic ones (features())
        if kind[j] != 2:
            m += 1
    k = 0
    for j in range(dof):
        if kind[j] == 2:
            continue
        v = q[j]
        if kind[j] == 0:
            v = min(max(v, lower[j]), upper[j])
        x[k] = math.sin(v)
        x[m + k] = math.cos(v)
        k += 1
    f = 2 * m
    for j in range(dof):
        if kind[j] == 2:
            v = min(max(q[j], lower[j]), upper[j])
            half = max((upper[j] - lower[j]) / 2, 1e-12)
            x[f] = (v - (upper[j] + lower[j]) / 2) / half
            f += 1
    nq = weight.shape[1]
    top = -np.inf
    for i in range(nq):
        s = offset[i]
        for a in range(f):
            s += x[a] * weight[a, i]
        z[i] = s
        top = max(top, s)
    total = 0.0
    for i in range(nq):
        z[i] = math.exp(z[i] - top)
        total += z[i]
    n = out.shape[0]
    for d in range(n):
        acc = 0.0
        for i in range(nq):
            s = offsets[i, d]
            for a in range(f):
                s += x[a] * slopes[i, a * n + d]
            acc += z[i] * s
        out[d] = acc / total * scale[d]


@njit(cache=True, nogil=True)
def inverse(phi, iterations, lower, upper, kind, weight, offset, offsets, slopes, scale):
    """``(θ [B, dof], gap [B, dof])`` with ``θ = φ − Δq(θ)`` by fixed-point iteration and ``gap = θ + Δq(θ) − φ``."""
    b, dof = phi.shape
    theta = np.empty_like(phi)
    gap = np.empty_like(phi)
    x = np.empty(weight.shape[0])
    z = np.empty(weight.shape[1])
    dq = np.empty(dof)
    for r in range(b):
        t = phi[r].copy()
        for _ in range(iterations):
            _correction(t, lower, upper, kind, weight, offset, offsets, slopes, scale, x, z, dq)
            for j in range(dof):
                t[j] = phi[r, j] - dq[j]
        _correction(t, lower, upper, kind, weight, offset, offsets, slopes, scale, x, z, dq)
        for j in range(dof):
            theta[r, j] = t[j]
            gap[r, j] = t[j] + dq[j] - phi[r, j]
    return theta, gap


@njit(cache=True, nogil=True)
def inverse_checked(phi, iterations, lower, upper, kind, weight, offset, offsets, slopes, scale, lo, hi, threshold):
    """:func:`inverse`'s ``θ``, and per row whether it lies within ``[lo, hi]`` with a gap whose 1-norm is at most
    ``threshold``."""
    theta, gap = inverse(phi, iterations, lower, upper, kind, weight, offset, offsets, slopes, scale)
    exact = np.ones(theta.shape[0], dtype=np.bool_)
    for r in range(theta.shape[0]):
        total = 0.0
        for j in range(theta.shape[1]):
            if theta[r, j] < lo[j] or theta[r, j] > hi[j]:
                exact[r] = False
            total += abs(gap[r, j])
        if total > threshold:
            exact[r] = False
    return theta, exact
