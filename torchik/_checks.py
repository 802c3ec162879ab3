"""Argument validation shared by the quantizers and the models (the lowest layer, next to ``linalg``).

Every helper takes ``(owner, name, value)`` in that order, where ``owner`` is what the message starts with
(``"KMeans"``, ``"RBFN.fit"``) and ``name`` the argument. A wrong type raises ``TypeError``, a bad value
``ValueError``; each message names the owner once, the argument, what was expected and what was given.
A model that builds a quantizer validates the shared options itself first, so a message is never
prefixed twice (``"RBFN: KMeans: ..."``).
"""

from __future__ import annotations

import math
import numbers
import os
import sys
import warnings
from collections.abc import Sequence

import torch
from torch import Tensor

__all__ = [
    "check_bool",
    "check_choice",
    "check_data",
    "check_device",
    "check_finite",
    "check_float_dtype",
    "check_int",
    "check_number",
    "check_seed",
    "resolve_device",
    "warn",
]

# torch.Generator.manual_seed accepts exactly this range.
_SEED_MIN, _SEED_MAX = -(2**63), 2**64 - 1

_INTERNAL = tuple(os.path.dirname(m.__file__) + os.sep for m in (sys.modules["torchik"], torch))


def _type_name(value: object) -> str:
    return type(value).__name__


def check_int(owner: str, name: str, value: object, *, minimum: int = 1) -> int:
    """An integer hyper-parameter ``>= minimum`` (a bool is not an int here).

    Raises:
        TypeError: If ``value`` is not an integer.
        ValueError: If it is below ``minimum``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{owner}: {name} must be an int, got {_type_name(value)}")
    if value < minimum:
        raise ValueError(f"{owner}: {name} must be >= {minimum}, got {value}")
    return int(value)


def check_number(
    owner: str, name: str, value: object, *, positive: bool = True, below: float | None = None
) -> float:
    """A finite real number: ``> 0`` if ``positive`` else ``>= 0``, and ``< below`` when given.

    A tensor is refused with a hint rather than read: ``float(t)`` of a tensor on an accelerator is a
    host sync the caller should see.

    Raises:
        TypeError: If ``value`` is not a real number.
        ValueError: If it is NaN, inf or out of range.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        hint = "; pass a Python number, e.g. float(t)" if isinstance(value, Tensor) else ""
        raise TypeError(f"{owner}: {name} must be a number, got {_type_name(value)}{hint}")
    v = float(value)
    low_ok = v > 0 if positive else v >= 0
    if not (math.isfinite(v) and low_ok and (below is None or v < below)):
        bound = "> 0" if positive else ">= 0"
        span = f"in [0, {below})" if below is not None and not positive else f"a finite number {bound}"
        raise ValueError(f"{owner}: {name} must be {span}, got {value!r}")
    return v


def check_bool(owner: str, name: str, value: object) -> bool:
    """A flag that must be a real ``bool`` (``1`` or ``"yes"`` are refused)."""
    if not isinstance(value, bool):
        raise TypeError(f"{owner}: {name} must be a bool, got {_type_name(value)}")
    return value


def check_choice(owner: str, name: str, value: object, choices: Sequence[str]) -> str:
    """One of a few strings."""
    if not isinstance(value, str):
        raise TypeError(f"{owner}: {name} must be one of {tuple(choices)}, got {_type_name(value)}")
    if value not in choices:
        raise ValueError(f"{owner}: {name} must be one of {tuple(choices)}, got {value!r}")
    return value


def check_seed(owner: str, name: str, value: object) -> int | None:
    """A seed for ``torch.Generator.manual_seed``, or None (a fresh seed is drawn)."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{owner}: {name} must be an int or None, got {_type_name(value)}")
    if not _SEED_MIN <= value <= _SEED_MAX:
        raise ValueError(f"{owner}: {name} must be in [-2**63, 2**64 - 1], got {value}")
    return int(value)


def check_finite(owner: str, name: str, t: Tensor) -> None:
    """Raise ``ValueError`` if ``t`` holds NaN or inf."""
    if not bool(torch.isfinite(t).all()):
        raise ValueError(f"{owner}: {name} contains NaN or inf; expected finite values")


def check_data(owner: str, name: str, t: object, *, ndim: int | None = 2, width: int | None = None) -> Tensor:
    """A finite floating-point data tensor with at least one column.

    Half precisions are refused: distances and Gram matrices over many samples lose most of their digits
    in them, and several kernels (``pdist``, Cholesky) do not exist for them on the CPU.

    Args:
        owner: Message prefix.
        name: Argument name.
        t: The tensor. Shape ``[N, D]`` when ``ndim`` is 2, ``[..., D]`` when ``ndim`` is None.
        ndim: Required number of dimensions, or None for any ``>= 1``.
        width: Required last dimension D, or None for any ``>= 1``.

    Returns:
        ``t`` itself.

    Raises:
        TypeError: If ``t`` is not a tensor, or not float32/float64.
        ValueError: On a wrong shape, a zero width, NaN or inf.
    """
    if not isinstance(t, Tensor):
        raise TypeError(f"{owner}: {name} must be a torch.Tensor, got {_type_name(t)}")
    if t.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"{owner}: {name} must be float32 or float64, got {t.dtype} (convert with .float())")
    shape = "[N, D]" if ndim == 2 else f"[..., {width if width is not None else 'D'}]"
    if (ndim is not None and t.ndim != ndim) or t.ndim < 1:
        raise ValueError(f"{owner}: expected {name} of shape {shape}, got {tuple(t.shape)}")
    if width is not None and t.shape[-1] != width:
        raise ValueError(f"{owner}: expected {name} of shape [..., {width}], got {tuple(t.shape)}")
    if t.shape[-1] == 0:
        raise ValueError(f"{owner}: {name} has zero width {tuple(t.shape)}; expected at least one column")
    check_finite(owner, name, t)
    return t


def check_device(owner: str, name: str, t: Tensor, state: Tensor) -> None:
    """Raise ``ValueError`` if ``t`` is not on the device of the fitted ``state`` (no silent copies)."""
    if t.device != state.device:
        raise ValueError(
            f"{owner}: {name} is on {t.device} but the fitted state is on {state.device}; "
            f"move one of them with .to(device)"
        )


def resolve_device(owner: str, name: str, device: object) -> torch.device:
    """``device`` as a :class:`torch.device` that can hold tensors, or a TypeError/ValueError naming ``owner``."""
    if not isinstance(device, (str, torch.device)):
        raise TypeError(f"{owner}: {name} must be a str or torch.device, got {_type_name(device)}")
    try:
        resolved = torch.device(device)
        torch.empty(0, device=resolved)
    except (RuntimeError, AssertionError, ValueError) as err:  # unknown names and backends missing here
        raise ValueError(f"{owner}: {name} {str(device)!r} is not available: {err}") from None
    return resolved


def check_float_dtype(owner: str, name: str, dtype: object) -> torch.dtype:
    """``dtype`` if it is a floating-point torch dtype, else a TypeError naming ``owner``."""
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise TypeError(f"{owner}: {name} must be a floating-point torch.dtype such as torch.float64, got {dtype!r}")
    return dtype


def warn(message: str, category: type[Warning] = RuntimeWarning) -> None:
    """``warnings.warn`` attributed to the first caller outside torchik and torch (the user's own call).

    A fixed ``stacklevel`` points at the right line only for one call path; the same warning is reached
    from ``fit``, ``step``, ``fit_ensemble`` and ``forward`` through ``nn.Module.__call__``.
    """
    frame = sys._getframe(1)
    level = 2
    while frame is not None and frame.f_code.co_filename.startswith(_INTERNAL):
        frame = frame.f_back
        level += 1
    warnings.warn(message, category, stacklevel=level)
