"""State-dict support shared by the quantizers and the models."""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor, nn


def adopt_saved_buffers(module: nn.Module, state_dict: Mapping[str, Tensor], prefix: str) -> None:
    """Give ``module``'s own buffers the shape and dtype of their saved values, before ``load_state_dict`` copies.

    Learned buffers' shapes depend on the data (prototypes, local maps, LWR's stored samples), and an unfitted
    instance holds empty placeholders; ``load_state_dict`` only copies into matching shapes. Call it from
    ``_load_from_state_dict``; each submodule handles its own buffers.
    """
    for name, buf in module._buffers.items():
        key = prefix + name
        if key in state_dict and buf is not None:
            saved = state_dict[key]
            if saved.shape != buf.shape or saved.dtype != buf.dtype:
                module._buffers[name] = torch.empty_like(saved, device=buf.device)


def check_saved_class(module: nn.Module, state_dict: Mapping[str, object], prefix: str) -> None:
    """Refuse a state saved from another class (an RBFN state into an LMN), before anything is copied.

    The models save their class name in their extra state (``get_extra_state``); buffers of similar names
    but other meanings would otherwise load and fail, or mislead, at predict time.
    """
    saved = state_dict.get(prefix + "_extra_state")
    if isinstance(saved, Mapping) and "class" in saved and saved["class"] != type(module).__name__:
        raise ValueError(
            f"{type(module).__name__}.load_state_dict: the state was saved from a {saved['class']}, "
            f"not a {type(module).__name__}"
        )


def allow_legacy_state(state_dict: Mapping[str, object], prefix: str, missing_keys: list[str]) -> None:
    """Accept a state saved before the hyper-parameters travelled in it (no ``_extra_state`` entry).

    Such a state loads as it always did: the instance keeps its own constructor hyper-parameters. Call it
    after the base ``_load_from_state_dict``, which lists the entry as missing.
    """
    key = prefix + "_extra_state"
    if key not in state_dict and key in missing_keys:
        missing_keys.remove(key)
