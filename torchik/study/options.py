"""The values ``torchik study``'s command line offers, importable without torch, so that ``torchik study
--help`` lists them in a fraction of a second.

Each but :data:`MAX_SEED` duplicates the source it names (a test checks that they agree): the heavy modules own
the values, this one only spells them for the parser. :data:`MAX_SEED` lives here.
"""

from __future__ import annotations

__all__ = ["BUILTIN_ROBOTS", "BACKENDS", "CONNECT_TIMEOUT", "MAX_SEED"]

#: :data:`torchik.robots.BUILTIN_ROBOTS`.
BUILTIN_ROBOTS: tuple[str, ...] = ("planar2r", "puma560", "hp6")

#: :data:`torchik.study.backends.BACKENDS`.
BACKENDS: tuple[str, ...] = ("local", "ray")

#: Largest seed of the study and of every command's ``--seed`` (:func:`torchik.cli.common.seed`): torch generators
#: take 64-bit seeds; torchik keeps them non-negative.
MAX_SEED = 2**63 - 1

#: :data:`torchik.study.backends.CONNECT_TIMEOUT`: seconds a Ray cluster named by ``--address`` has to answer.
CONNECT_TIMEOUT = 30.0
