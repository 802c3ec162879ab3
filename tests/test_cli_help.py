"""``torchik --help`` and the help of ``study``, ``ik``, ``calibrate`` and ``data`` print without importing
Lightning or torch (checked in a fresh interpreter's ``sys.modules``, not by timing), and the torch-free
spellings of the study's options agree with the modules that own them."""

from __future__ import annotations

import json
import os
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


def _probe(argv: list[str], env: dict | None = None) -> dict:
    done = subprocess.run([sys.executable, "-c", _PROBE.format(argv=argv)], capture_output=True, text=True,
                          check=True, env=None if env is None else {**os.environ, **env})
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("argv, shown", [
    (["--help"], ["study", "ik", "fit", "validate", "test", "predict", "data", "figures"]),
    (["study", "--help"], ["--robot", "planar2r", "--models", "RBFN,LMN,LWR,LLM,CP,KSOM", "--backend"]),
    (["ik", "--help"], ["fit"]),
    (["calibrate", "--help"], ["--robot", "--holdout", "--residual"]),
    (["data", "--help"], ["--seed"]),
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


def test_lightning_help_is_generated_once_then_read_without_lightning(tmp_path):
    env = {"XDG_CACHE_HOME": str(tmp_path), "COLUMNS": "100"}
    first = _probe(["fit", "--help"], env)
    assert first["code"] == 0 and "lightning" in first["heavy"] and "--config" in first["help"]
    (cached,) = (tmp_path / "torchik" / "help").glob("fit-*.txt")
    second = _probe(["fit", "--help"], env)
    assert second == {"code": 0, "help": first["help"], "heavy": []}
    # Another terminal width is another help text: generated again, not read from the first one's file.
    third = _probe(["fit", "--help"], {**env, "COLUMNS": "60"})
    assert "lightning" in third["heavy"] and len(list(cached.parent.glob("fit-*.txt"))) == 2


def test_torch_free_spellings_agree_with_their_owners():
    from torchik.cli.lightning import SUBCOMMANDS
    from torchik.lightning.cli import TorchikCLI
    from torchik.robots import BUILTIN_ROBOTS
    from torchik.study import options, reference
    from torchik.study.backends import BACKENDS, CONNECT_TIMEOUT
    from torchik.study.registry import MODEL_NAMES

    assert options.BUILTIN_ROBOTS == BUILTIN_ROBOTS
    assert options.BACKENDS == BACKENDS
    assert options.CONNECT_TIMEOUT == CONNECT_TIMEOUT
    assert reference.MODELS == MODEL_NAMES
    assert set(SUBCOMMANDS) == set(TorchikCLI.subcommands()) == {"fit", "validate", "test", "predict"}


def test_lightning_package_names_load_on_first_use():
    import torchik.lightning as tl
    from torchik.lightning.task import LocalModelTask

    assert tl.LocalModelTask is LocalModelTask
    with pytest.raises(AttributeError):
        tl.NoSuchName  # noqa: B018
