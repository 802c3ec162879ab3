"""The SOM's numerical kernels: the online epoch loop (TorchScript), its threading, and exact squared distances.

Kept apart from :mod:`torchik.quantizers.som` (the map, its schedules and state) because they are the part
tuned for speed; see that module's docstring for why the online loop looks the way it does.
"""

from __future__ import annotations

import contextlib
import functools
import warnings

import torch
from torch import Tensor

__all__ = ["online_epoch", "one_thread", "sq_distances"]


def _online_epoch_impl(grid_index: Tensor, kernel: Tensor, xs: Tensor, w: Tensor) -> Tensor:
    # xs [R, N, d] in visiting order; w [R, d, Q], updated in place; grid_index [Q, Q] (long) the squared grid
    # distances; kernel [N, G], row t the step's eta(k) h as a function of the squared grid distance.
    # Every op writes into a buffer allocated once: at these sizes (R Q d of 100 to 10^4 elements) allocation
    # is a good part of an op's cost, and the loop is nothing but tiny ops.
    r, q = w.shape[0], w.shape[2]
    diff = torch.empty_like(w)
    sq = torch.empty_like(w)
    dist = torch.empty((r, q), dtype=w.dtype, device=w.device)
    win = torch.empty((r,), dtype=torch.long, device=w.device)
    cell = torch.empty((r, q), dtype=torch.long, device=w.device)
    h = torch.empty((r, 1, q), dtype=w.dtype, device=w.device)
    h_rows = h.view(r, q)
    rows = kernel.unbind(0)
    for t, xt in enumerate(xs.unsqueeze(3).unbind(1)):
        torch.sub(xt, w, out=diff)
        torch.mul(diff, diff, out=sq)
        torch.sum(sq, 1, out=dist)
        torch.argmin(dist, -1, out=win)
        torch.index_select(grid_index, 0, win, out=cell)
        torch.take(rows[t], cell, out=h_rows)
        w.addcmul_(h, diff)
    return w


@functools.cache
def online_epoch():
    # TorchScript takes the Python interpreter out of the per-update loop, which is most of an update's cost at
    # R = 1 (measured against the same loop run eagerly). It is deprecated in favour of torch.compile, which cannot
    # compile a sequential loop of tiny ops without unrolling it, so its deprecation warning is silenced
    # here; should scripting ever be removed, the same loop runs eagerly. Compiled on first use.
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", category=DeprecationWarning)
            return torch.jit.script(_online_epoch_impl)
    except Exception:  # noqa: BLE001 - any failure to script means: run the plain function
        return _online_epoch_impl


@contextlib.contextmanager
def one_thread():
    # An online epoch is thousands of tiny ops plus a few of 10^5 elements (the kernel table, the shuffle, the
    # finiteness check), which ATen splits over its threads. Waking a second thread costs more than such an op:
    # on a 2-core machine with one core busy (another process, or the study's parallel workers) an op of
    # 2 x 10^5 elements took 7-9 ms on two threads and 0.1-0.3 ms on one, a third of an epoch's time at
    # R = 1. The tiny ops are below ATen's grain size and run on one thread anyway. Restored on exit;
    # setting the count costs well under a microsecond.
    n = torch.get_num_threads()
    if n > 1:
        torch.set_num_threads(1)
    try:
        yield
    finally:
        if n > 1:
            torch.set_num_threads(n)


def sq_distances(x: Tensor, w: Tensor, chunk_elems: int = 1 << 22) -> Tensor:
    """Squared distances from differences (not the ``|x|² - 2 x·w + |w|²`` expansion), chunked over ``B``.

    Exact to rounding, so winners agree with the online rule's own distances and with a brute-force argmin.

    Args:
        x: Points, one set per map. Shape ``[R, B, d]``.
        w: Prototypes. Shape ``[R, Q, d]``.

    Returns:
        Squared distances. Shape ``[R, B, Q]``.
    """
    r, b, d = x.shape
    q = w.shape[-2]
    step = max(1, chunk_elems // max(1, r * q))
    parts = []
    for s in range(0, b, step):
        xc = x[:, s : s + step]
        # A sum over the few coordinates in turn: much faster than a reduction over a tiny last dimension.
        acc = (xc[..., 0, None] - w[:, None, :, 0]).square()
        for j in range(1, d):
            acc += (xc[..., j, None] - w[:, None, :, j]).square()
        parts.append(acc)
    return torch.cat(parts, dim=1) if parts else x.new_zeros(r, 0, q)
