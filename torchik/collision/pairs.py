"""The self-collision pairs: which link pairs the queries check, and why the others are left out.

Without an SRDF, the pairs are chosen the way the MoveIt setup assistant chooses them, on the model's covers:

* ``"adjacent"``: a link and its nearest ancestor with collision geometry (they touch at their joint);
* ``"default"``: in collision at the default configuration (0 clamped into the joint limits);
* ``"always"``: in collision on at least 95 % of the random configurations;
* ``"never"``: in collision on none of the random configurations (uniform within the limits).

Every other pair of links with geometry is checked.
"""

from __future__ import annotations

import itertools

import torch

__all__ = ["ALWAYS", "adjacent_pairs", "generate_pairs"]

ALWAYS = 0.95
"""A pair in collision on at least this share of the random configurations is left out as ``"always"``."""


def adjacent_pairs(links: tuple[str, ...], parents: dict[str, str | None]) -> set[tuple[str, str]]:
    """Each link of ``links`` with its nearest ancestor in ``links`` (``parents``: the URDF's parent links)."""
    keep = set(links)
    out = set()
    for link in links:
        up = parents.get(link)
        while up is not None and up not in keep:
            up = parents.get(up)
        if up is not None:
            out.add(tuple(sorted((link, up))))
    return out


def generate_pairs(model, samples: int, seed: int) -> dict[tuple[str, str], str]:
    """The pairs to leave out, with their reasons (see the module docstring), for the model's links.

    ``model`` provides ``link_names_``, ``parents_``, ``robot`` and ``_pair_collisions(theta, pairs)``.
    """
    links = model.link_names_
    reasons: dict[tuple[str, str], str] = {p: "adjacent" for p in adjacent_pairs(links, model.parents_)}
    rest = [p for p in itertools.combinations(sorted(links), 2) if p not in reasons]
    if not rest:
        return reasons
    lower, upper = model.robot.joint_limits.to(torch.float64).cpu().unbind(-1)
    default = torch.zeros(1, model.robot.dof, dtype=torch.float64).clamp(lower, upper)
    hit = model._pair_collisions(default, rest)[0]
    for p, h in zip(rest, hit.tolist()):
        if h:
            reasons[p] = "default"
    rest = [p for p in rest if p not in reasons]
    if rest and samples > 0:
        gen = torch.Generator().manual_seed(seed)
        theta = lower + (upper - lower) * torch.rand(samples, model.robot.dof, generator=gen, dtype=torch.float64)
        share = model._pair_collisions(theta, rest).to(torch.float64).mean(0)
        for p, s in zip(rest, share.tolist()):
            if s >= ALWAYS:
                reasons[p] = "always"
            elif s == 0:
                reasons[p] = "never"
    return reasons
