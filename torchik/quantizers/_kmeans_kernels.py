"""Compiled exact Lloyd assignment with per-sample distance bounds (optional: numba, ``pip install torchik[fast]``).

Large K-means runs on the CPU spend nearly all their time assigning every sample to its nearest centre. After
the first iterations most samples keep their centre, and most centres are provably not the nearest, so this
path skips them with distance bounds (the group filter of Ding et al., "Yinyang K-means", ICML 2015):

* The centres are split once, at the start of a run, into G groups of nearby centres (a few Lloyd iterations
  on the initial centres), stored contiguously in group order.
* Every sample keeps an upper bound ``u`` on its distance to its own centre and, per group, a lower bound
  ``l_g`` on its distance to every other centre of that group.
* When the centres move by ``δ_i``, ``u`` grows by its centre's move and ``l_g`` shrinks by the largest move in
  group g (triangle inequality). A sample whose ``u`` is below every ``l_g`` keeps its centre; otherwise ``u``
  is made exact, and only the groups whose ``l_g`` is still below ``u`` are scanned.

The bounds only decide what needs to be computed. Every score that is computed is the same expression,
``‖c_i‖² + Σ_j x_j (−2 c_ij)`` summed in the same order, and ties go to the lowest centre index, so the winners
and scores equal those of a full scan of all centres (they are tested against one). A bound is trusted only
by a margin above the rounding error of these scores. Every sample is handled on its own, so the result does
not depend on the number of threads.

Memory above the data: ``N (G + 3)`` float64 values. G is about Q / 16, capped so that the bounds take at most
128 MB (``N G ≤ 2²⁴``). The kernels are unchecked: :class:`torchik.quantizers.KMeans` validates its data.
"""

from __future__ import annotations

import time

import numpy as np

from torchik._numba import AVAILABLE, ENV_ENABLED, keep_torch_threads, njit, prange, set_threads

__all__ = ["ENABLED", "GroupedAssignment", "n_groups"]

ENABLED = ENV_ENABLED
"""Whether large float64 CPU K-means runs take this path (tests switch it off to check the fallback)."""
GROUP_SIZE = 16
"""Centres per group. Measured (best of 3, 10 iterations, 2 threads, N = 200,000 UR5 positions): Q = 50 ran in
0.21 / 0.20 / 0.33 s with 8 / 16 / 32 centres per group, Q = 1000 in 0.51 / 0.50 / 0.48 s; on uniform 7-D data
(Q = 1000) 16 gave 1.1-1.8 s against 1.7-1.9 s with 32 (timings on this shared machine vary by ±40 %)."""
MAX_BOUNDS = 1 << 24
"""Most per-group lower bounds kept (N G), 128 MB in float64."""
_BLOCK = 256
"""Samples per parallel work item."""


def n_groups(n: int, q: int) -> int:
    """Number of centre groups for N samples and Q centres."""
    return max(1, min(q // GROUP_SIZE, MAX_BOUNDS // max(1, n)))


if AVAILABLE:

    @njit(cache=True, fastmath={"nnan", "nsz"}, inline="always")
    def _vmin(v, lo, hi):
        # The minimum of v[lo:hi]; min is exact in any order, so the loop may be vectorized.
        m = np.inf
        for i in range(lo, hi):
            m = min(m, v[i])
        return m

    @njit(cache=True, inline="always")
    def _score(xk, cneg, csq, p):
        s = csq[p]
        for j in range(xk.shape[0]):
            s += xk[j] * cneg[j, p]
        return s

    @njit(cache=True, inline="always")
    def _dist(score, xsq):
        return np.sqrt(max(score + xsq, 0.0))

    @njit(cache=True, inline="always")
    def _clear(u, lower, margin, err):
        # True when a distance upper bound u is surely below a lower bound, beyond the scores' rounding.
        t = lower - margin
        v = u + margin
        return t > 0.0 and v < t and v * v + err < t * t

    @njit(cache=True, inline="always")
    def _scan(xk, cneg, csq, lo, hi, buf):
        # Scores of positions lo:hi into buf[lo:hi] (vectorized over the positions), then their minimum, its
        # first position and the second smallest score (inf for a group of one).
        for p in range(lo, hi):
            buf[p] = csq[p]
        for j in range(xk.shape[0]):
            xj = xk[j]
            for p in range(lo, hi):
                buf[p] += xj * cneg[j, p]
        m1 = _vmin(buf, lo, hi)
        p1 = lo
        while p1 < hi - 1 and buf[p1] != m1:
            p1 += 1
        buf[p1] = np.inf
        m2 = _vmin(buf, lo, hi)
        buf[p1] = m1
        return m1, p1, m2

    @njit(cache=True, parallel=True)
    def _grouped_start(x, xsq, cneg, csq, order, starts, score, index, upper, lower):
        # Full scan. Position p holds centre order[p]; group g is positions starts[g]:starts[g + 1], each group
        # in increasing centre index, so the first minimum of a group has the group's lowest tied index.
        n, d = x.shape
        q = csq.shape[0]
        g_n = starts.shape[0] - 1
        for b in prange((n + _BLOCK - 1) // _BLOCK):
            buf = np.empty(q)
            gmin = np.empty(g_n)
            for k in range(b * _BLOCK, min((b + 1) * _BLOCK, n)):
                for p in range(q):
                    buf[p] = csq[p]
                for j in range(d):
                    xj = x[k, j]
                    for p in range(q):
                        buf[p] += xj * cneg[j, p]
                best = np.inf
                bp = 0
                bg = 0
                for g in range(g_n):
                    m = _vmin(buf, starts[g], starts[g + 1])
                    gmin[g] = m
                    if m <= best:
                        p = starts[g]
                        while p < starts[g + 1] - 1 and buf[p] != m:
                            p += 1
                        if m < best or order[p] < order[bp]:
                            best = m
                            bp = p
                            bg = g
                buf[bp] = np.inf
                gmin[bg] = _vmin(buf, starts[bg], starts[bg + 1])
                score[k] = best
                index[k] = order[bp]
                upper[k] = _dist(best, xsq[k])
                for g in range(g_n):
                    lower[k, g] = _dist(gmin[g], xsq[k])

    @njit(cache=True, parallel=True)
    def _grouped_step(x, xsq, cneg, csq, order, starts, group, position, delta, gdelta, margin, err,
                      score, index, upper, lower):
        # Bounded re-assignment after the centres moved by delta (per position; gdelta the largest per group).
        n = x.shape[0]
        q = csq.shape[0]
        g_n = starts.shape[0] - 1
        for b in prange((n + _BLOCK - 1) // _BLOCK):
            buf = np.empty(q)
            gmin = np.empty(g_n)
            gsecond = np.empty(g_n)
            gpos = np.empty(g_n, np.int64)
            scanned = np.zeros(g_n, np.bool_)
            for k in range(b * _BLOCK, min((b + 1) * _BLOCK, n)):
                xk = x[k]
                pa = position[index[k]]
                u = upper[k] + delta[pa]
                glb = np.inf
                for g in range(g_n):
                    lower[k, g] -= gdelta[g]
                    glb = min(glb, lower[k, g])
                s = _score(xk, cneg, csq, pa)
                score[k] = s
                if _clear(u, glb, margin, err):
                    upper[k] = u
                    continue
                u = _dist(s, xsq[k])
                upper[k] = u
                if _clear(u, glb, margin, err):
                    continue
                best = s
                bp = pa
                for g in range(g_n):
                    scanned[g] = not _clear(u, lower[k, g], margin, err)
                    if scanned[g]:
                        m1, p1, m2 = _scan(xk, cneg, csq, starts[g], starts[g + 1], buf)
                        gmin[g] = m1
                        gsecond[g] = m2
                        gpos[g] = p1
                        if m1 < best or (m1 == best and order[p1] < order[bp]):
                            best = m1
                            bp = p1
                if bp != pa:
                    ga = group[pa]
                    if not scanned[ga]:  # the old centre now bounds its group from below
                        lower[k, ga] = min(lower[k, ga], u)
                    upper[k] = _dist(best, xsq[k])
                    score[k] = best
                    index[k] = order[bp]
                for g in range(g_n):
                    if scanned[g]:
                        lower[k, g] = _dist(gsecond[g] if gpos[g] == bp else gmin[g], xsq[k])


def _groups(c: np.ndarray, g_n: int) -> np.ndarray:
    """Group label of every centre: a few Lloyd iterations on the centres, from evenly spaced ones."""
    centres = c[np.linspace(0, c.shape[0] - 1, g_n).astype(np.int64)].copy()
    sq = (c * c).sum(1)
    for _ in range(5):
        labels = np.argmin(sq[:, None] - 2.0 * c @ centres.T + (centres * centres).sum(1)[None, :], axis=1)
        for g in range(g_n):
            members = labels == g
            if members.any():
                centres[g] = c[members].mean(0)
    return labels


class GroupedAssignment:
    """The exact nearest centre of every training sample across the iterations of one K-means run.

    The first call scans all centres and sets up the bounds; each later call (with the centres moved)
    re-assigns through the bounds. The samples are fixed for the object's lifetime.

    Args:
        x: Training samples, float64 and C-contiguous, small enough that no score overflows (KMeans scales
            larger data first). Shape ``[N, d]``.
        n_clusters: Number of centres Q of every call.
        xsq: The samples' squared norms ``‖x_k‖²``. Shape ``[N]``.
    """

    def __init__(self, x: np.ndarray, n_clusters: int, xsq: np.ndarray) -> None:
        self.x = x
        self.xsq = xsq
        self.n_clusters = n_clusters
        self._prev: np.ndarray | None = None
        self._index = np.empty(x.shape[0], np.int64)
        self._upper = np.empty(x.shape[0])
        self._lower: np.ndarray | None = None
        self._full, self._backoff, self._full_s = 0, 1, 0.0

    def __call__(self, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-sample minimum score ``min_i ‖c_i‖² − 2 x·c_i`` ``[N]`` and the winners ``[N]`` (int64)."""
        c = np.ascontiguousarray(c, dtype=np.float64)
        score = np.empty(self.x.shape[0])
        if self._prev is None:
            labels = _groups(c, n_groups(self.x.shape[0], self.n_clusters))
            self.order = np.argsort(labels, kind="stable")
            counts = np.bincount(labels)
            counts = counts[counts > 0]  # a group left empty is dropped
            self.starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
            self.group = np.repeat(np.arange(counts.shape[0]), counts)
            self.position = np.empty(self.n_clusters, np.int64)
            self.position[self.order] = np.arange(self.n_clusters)
            self._lower = np.empty((self.x.shape[0], counts.shape[0]))
        cs = c[self.order]
        cneg, csq = np.ascontiguousarray(-2.0 * cs.T), np.einsum("ij,ij->i", cs, cs)
        with keep_torch_threads():  # numba's OpenMP layer would change torch's thread count
            set_threads()
            t0 = time.perf_counter()
            if self._prev is None or self._full > 0:
                _grouped_start(self.x, self.xsq, cneg, csq, self.order, self.starts,
                               score, self._index, self._upper, self._lower)
                self._full = max(0, self._full - 1)
                self._full_s = time.perf_counter() - t0
            else:
                delta = np.sqrt(((c - self._prev) ** 2).sum(1))[self.order]
                gdelta = np.maximum.reduceat(delta, self.starts[:-1])
                # A bound on the rounding error of a score |‖c‖² − 2 x·c| (d + 1 products and sums, 2|x·c| <=
                # ‖x‖² + ‖c‖²), in squared distance; its square root bounds the error of a distance taken from it.
                err = 4.0 * (self.x.shape[1] + 2) * np.finfo(np.float64).eps * (self.xsq.max() + 2.0 * csq.max())
                _grouped_step(self.x, self.xsq, cneg, csq, self.order, self.starts, self.group, self.position,
                              delta, gdelta, float(np.sqrt(err)), float(err), score, self._index, self._upper,
                              self._lower)
                # Where the bounds prune little (high dimensions, few groups, centres still moving far), a full
                # scan is cheaper: then the next 1, 2, 4, ... iterations scan all centres (which also makes the
                # bounds exact again). Both give the same result, so this choice by measured time changes the
                # speed only.
                if time.perf_counter() - t0 > self._full_s:
                    self._full, self._backoff = self._backoff, 2 * self._backoff
                else:
                    self._backoff = 1
        self._prev = c.copy()
        return score, self._index.copy()
