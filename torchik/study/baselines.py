"""The baselines of a study (:data:`torchik.study.registry.BASELINES`): each fitted once on run 0's split.

A baseline is not part of the study's protocol: it has no grid and no repeated runs. It is trained on run
0's training split, selects what it selects (early stopping, length-scale factors) on run 0's validation
split, and is scored on the study's fixed test set, so its test MS compares directly with the six models'.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import torch

from torchik import metrics
from torchik.study.backends import FIT_THREADS
from torchik.study.records import Splits
from torchik.study.registry import BASELINES

__all__ = ["fit_baselines"]


def fit_baselines(splits: Splits, *, quick: bool, seed: int,
                  status: Callable[[str], None] | None = None) -> dict[str, dict]:
    """Fit every baseline and score it on the test set.

    Args:
        splits: The study's splits (run 0 is used).
        quick: Use the baselines' quick settings.
        seed: The baselines' seed.
        status: Called with one line before and after each baseline's fit (``None``: silent).

    Returns:
        Per baseline name: ``settings``, ``test_ms`` and ``test_joint_mse`` (rad²), ``fit_seconds``; or
        ``error`` (one line) where a baseline could not be fitted, e.g. without GPyTorch.
    """
    say = status or (lambda line: None)
    out: dict[str, dict] = {}
    for name, spec in BASELINES.items():
        settings = spec.settings(quick)
        model = spec.build(quick, seed)
        say(f"baseline {name} ({_describe(settings)}): fitting on {splits.train_x[0].shape[0]} samples")
        start = time.perf_counter()
        threads = torch.get_num_threads()
        # The cells' thread count: on a loaded machine (the study's own workers, other jobs) torch's two or more
        # threads spin against each other; the MLP fit measured 3-4x slower at 2 threads than at 1 there.
        torch.set_num_threads(FIT_THREADS)
        try:
            model.fit(splits.train_x[0], splits.train_theta[0], val=(splits.val_x[0], splits.val_theta[0]))
        except (ImportError, ValueError) as exc:  # a missing optional dependency or data it cannot fit
            out[name] = {"settings": _plain(settings), "error": " ".join(str(exc).split())}
            say(f"baseline {name}: not fitted: {out[name]['error']}")
            continue
        finally:
            torch.set_num_threads(threads)
        seconds = time.perf_counter() - start
        with torch.no_grad():
            per_joint = metrics.joint_mse(model(splits.test_x), splits.test_theta)
        out[name] = {"settings": _plain(settings), "test_ms": float(metrics.selection_metric(per_joint)),
                     "test_joint_mse": [float(v) for v in per_joint], "fit_seconds": seconds}
        say(f"baseline {name}: test MS {out[name]['test_ms']:.2e} rad² in {seconds:.1f} s")
    return out


def _describe(settings: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in settings.items()) or "defaults"


def _plain(settings: dict) -> dict:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in settings.items()}
