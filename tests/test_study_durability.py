"""Durable study outputs: kill -9 and resume, corrupt cache records, two settings in one ``--out``, URDFs
named like a built-in or like another URDF, and hostile ``<robot name>`` s that must never become paths."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from torchik.cli import study
from torchik.study import config, registry, runner
from torchik.study.outputs import slug
from study_helpers import strip_timings

ROOT = Path(__file__).resolve().parents[1]
PLANAR = (ROOT / "urdf" / "planar2r.urdf").read_text()


def _files(root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in root.rglob("*")}


def _cfg(out, **kw) -> config.StudyConfig:
    base = dict(robot="planar2r", models=("RBFN",), runs=2, quick=True, seed=5, out=out, progress=False,
                figures=False, tensorboard=False, grid_override={"RBFN": registry.get("RBFN").grid(2, True)[:2]})
    return config.StudyConfig(**{**base, **kw})


# ------------------------------------------------------------------------------------------- kill and resume
def test_sigkill_and_resume_gives_the_same_results(tmp_path):
    models = ("RBFN", "LLM", "CP", "KSOM")
    out = tmp_path / "killed"
    argv = ["study", "--robot", "planar2r", "--models", ",".join(models), "--quick", "--runs", "2", "--seed", "4",
            "--no-progress", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "torchik.cli", *argv], env={**os.environ, "PYTHONPATH": str(ROOT)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    cache = out / "planar2r" / "cache"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None and len(list(cache.rglob("*.pt"))) < 2:
        time.sleep(0.01)
    assert proc.poll() is None, "the study finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    done = len(list(cache.rglob("*.pt")))
    assert 2 <= done < 10 and not (out / "planar2r" / "results.json").exists()

    cfg = config.StudyConfig(robot="planar2r", models=models, runs=2, quick=True, seed=4, out=out, progress=False,
                             figures=False, tensorboard=False)
    resumed = runner.run_study(cfg)
    assert len(resumed.stats.cached) >= done and len(resumed.stats.cached) + len(resumed.stats.fitted) == 10
    fresh = runner.run_study(replace(cfg, out=tmp_path / "fresh"))
    assert strip_timings(resumed.summary) == strip_timings(fresh.summary)


# ------------------------------------------------------------------------------------------- corrupt records
def _corruptions(entry: dict) -> dict:
    states = [{k: torch.zeros(7) for k in s} for s in entry["states"]]
    return {
        "not torch": b"not a torch file",
        "a tensor": torch.zeros(3),
        "a list": [1, 2, 3],
        "missing field": {k: v for k, v in entry.items() if k != "states"},
        "extra field": {**entry, "evil": 1},
        "wrong val_mse shape": {**entry, "val_mse": entry["val_mse"][:1]},
        "NaN val_mse": {**entry, "val_mse": torch.full_like(entry["val_mse"], float("nan"))},
        "val_mse not a tensor": {**entry, "val_mse": [[0.1], [0.2]]},
        "other seeds": {**entry, "seeds": [s + 1 for s in entry["seeds"]]},
        "too few states": {**entry, "states": entry["states"][:1]},
        "states that do not load": {**entry, "states": states},
        "shown of wrong length": {**entry, "shown": []},
        "seconds not a number": {**entry, "seconds": "soon"},
        "recorded failure": {**entry, "error": "ValueError: x"},
    }


def test_every_corrupt_cache_record_is_refitted(tmp_path):
    cfg = _cfg(tmp_path)
    first = runner.run_study(cfg).summary
    # The selected cell: a corrupt record there would change the results, not only the refit count.
    key = cfg.grid_override["RBFN"][first["models"]["RBFN"]["selected_index"]].key
    path = tmp_path / "planar2r" / "cache" / "RBFN" / f"{key}.pt"
    entry = torch.load(path, weights_only=True)
    for label, bad in _corruptions(entry).items():
        if isinstance(bad, bytes):
            path.write_bytes(bad)
        else:
            torch.save(bad, path)
        result = runner.run_study(cfg)
        assert ("RBFN", path.stem) in result.stats.fitted, label
        assert strip_timings(result.summary) == strip_timings(first), label
    assert ("RBFN", path.stem) in runner.run_study(cfg).stats.cached  # the refit was cached again


# ------------------------------------------------------------------------------------------- two settings
def test_other_settings_are_refused_unless_overwrite(tmp_path, capsys):
    first = runner.run_study(_cfg(tmp_path, runs=1))
    before = {p: (first.root / p).read_bytes() for p in ("results.json", "report.md")}

    argv = ["--models", "RBFN", "--quick", "--seed", "5", "--runs", "2", "--out", str(tmp_path), "--no-progress"]
    assert study.main(argv) == 2  # refused before anything is fitted or written
    err = capsys.readouterr().err
    assert err.startswith("torchik: error: ") and "other settings" in err and "--overwrite" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert {p: (first.root / p).read_bytes() for p in before} == before
    with pytest.raises(ValueError, match="other settings"):
        runner.run_study(_cfg(tmp_path, runs=2))

    second = runner.run_study(_cfg(tmp_path, runs=2, overwrite=True))
    assert json.loads((second.root / "results.json").read_text())["protocol"]["runs"] == 2
    # The same settings again: a resume, every cell read from the cache.
    again = runner.run_study(_cfg(tmp_path, runs=2))
    assert again.stats.fitted == [] and again.stats.cached
    assert strip_timings(again.summary) == strip_timings(second.summary)


def test_a_foreign_folder_is_not_written_into(tmp_path):
    (tmp_path / "planar2r").mkdir()
    (tmp_path / "planar2r" / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a study's"):
        runner.run_study(_cfg(tmp_path))
    assert _files(tmp_path) == {"planar2r", "planar2r/notes.txt"}


# ------------------------------------------------------------------------------------------- URDF names
def _urdf(path: Path, name: str, text: str = PLANAR) -> str:
    path.write_text(text.replace('<robot name="planar2r">', f'<robot name="{name}">'))
    return str(path)


def _urdf_cfg(out, urdf, **kw):
    return _cfg(out, robot=urdf, samples=120, runs=1, **kw)


def test_urdf_named_like_a_builtin_gets_its_own_folder(tmp_path):
    out = tmp_path / "out"
    builtin = runner.run_study(_cfg(out, runs=1))
    saved = (builtin.root / "results.json").read_bytes()
    same_name = runner.run_study(_urdf_cfg(out, _urdf(tmp_path / "a.urdf", "planar2r")))
    other = PLANAR.replace('xyz="0.07 0.0 0.0"', 'xyz="0.08 0.0 0.0"')
    same_name_other_content = runner.run_study(_urdf_cfg(out, _urdf(tmp_path / "b.urdf", "planar2r", other)))
    roots = {builtin.root, same_name.root, same_name_other_content.root}
    assert len(roots) == 3 and all(r.parent == out.resolve() for r in roots)
    assert same_name.root.name.startswith("planar2r-") and builtin.root.name == "planar2r"
    assert (builtin.root / "results.json").read_bytes() == saved
    # The same URDF content under another file name is the same robot: its folder, resumed.
    copy = tmp_path / "copy.urdf"
    copy.write_text((tmp_path / "a.urdf").read_text())
    again = runner.run_study(_urdf_cfg(out, str(copy)))
    assert again.root == same_name.root and again.stats.fitted == []


@pytest.mark.parametrize("name", ["../../../tmp/x", "/abs/dir", "a/../../../b", "..", "\\..\\..\\w", ""])
def test_hostile_robot_names_never_leave_out(tmp_path, name):
    out = tmp_path / "a" / "b" / "c" / "out"
    hostile = name.replace("/abs/dir", str(tmp_path / "abs" / "dir"))
    result = runner.run_study(_urdf_cfg(out, _urdf(tmp_path / "hostile.urdf", hostile), figures=True))
    assert result.root.parent == out.resolve()
    assert set(os.listdir(tmp_path)) == {"a", "hostile.urdf"}  # nothing escaped, not even /abs/dir
    assert set(os.listdir(tmp_path / "a")) == {"b"} and set(os.listdir(tmp_path / "a" / "b" / "c")) == {"out"}
    for path in out.rglob("*"):
        assert path.resolve().is_relative_to(out.resolve())


def test_slug():
    assert slug("../../../tmp/x") == "tmp_x" and slug("/abs/dir") == "abs_dir" and slug("a/../../../b") == "a_b"
    assert slug("..") == "robot" and slug("") == "robot" and slug("UR5e arm") == "UR5e_arm"
    assert len(slug("x" * 500)) <= 48 and "/" not in slug("a/b") and "\\" not in slug("a\\b")


def test_resume_keeps_working_for_the_same_settings(tmp_path):
    cfg = _cfg(tmp_path)
    runner.run_study(cfg)
    again = runner.run_study(replace(cfg, jobs=1, progress=False))
    assert again.stats.fitted == []
