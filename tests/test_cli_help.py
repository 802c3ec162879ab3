"""``torchik --help``, ``torchik study --help`` and ``torchik ik --help`` print their help without importing
Lightning or torch (checked in a fresh interpreter's ``sys.modules``, not by timing), and the torch-free
spellings of the study's options agree with the modules that own them."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

_PROBE = """
import contextlib, io, json, sys
from torchik.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    try:
        code = main({argv!r})
    except SystemExit as exc:
        code = exc.code
heavy = sorted({{m.split(".")[0] for m in sys.modules}} & {{"lightning", "torch", "jsonargparse", "matplotlib"}})
print(json.dumps({{"code": code, "help": out.getvalue(), "heavy": heavy}}))
"""


def _probe(argv: list[str]) -> dict:
    done = subprocess.run([sys.executable, "-c", _PROBE.format(argv=argv)], capture_output=True, text=True,
                          check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("argv, shown", [
    (["--help"], ["study", "ik", "fit", "validate", "test", "predict", "data", "figures"]),
    (["study", "--help"], ["--robot", "planar2r", "--models", "RBFN,LMN,LWR,LLM,CP,KSOM", "--backend"]),
    (["ik", "--help"], ["fit"]),
])
def test_help_imports_neither_lightning_nor_torch(argv, shown):
    got = _probe(argv)
    assert got["code"] in (0, None)
    assert got["heavy"] == []
    for text in shown:
        assert text in got["help"]


def test_a_data_run_still_imports_torch_but_not_lightning():
    # The probe can see an import: ``torchik data`` needs torch (and must still not need Lightning).
    got = _probe(["data"])
    assert got["code"] == 0
    assert "torch" in got["heavy"] and "lightning" not in got["heavy"]


def test_torch_free_spellings_agree_with_their_owners():
    from torchik.lightning.cli import SUBCOMMANDS as LIGHTNING_SUBCOMMANDS
    from torchik.lightning.commands import SUBCOMMANDS
    from torchik.robots import BUILTIN_ROBOTS
    from torchik.study import options, reference
    from torchik.study.backends import BACKENDS
    from torchik.study.registry import MODEL_NAMES

    assert options.BUILTIN_ROBOTS == BUILTIN_ROBOTS
    assert options.BACKENDS == BACKENDS
    assert reference.MODELS == MODEL_NAMES
    assert SUBCOMMANDS == LIGHTNING_SUBCOMMANDS == ("fit", "validate", "test", "predict")


def test_lightning_package_names_load_on_first_use():
    import torchik.lightning as tl
    from torchik.lightning.task import LocalModelTask

    assert tl.LocalModelTask is LocalModelTask
    with pytest.raises(AttributeError):
        tl.NoSuchName  # noqa: B018
