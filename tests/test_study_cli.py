"""Hostile command lines for ``torchik study``, ``torchik figures`` and ``torchik data``: every argument error is
one ``torchik: error: ...`` line on stderr, exit status 2, no traceback, nothing written."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from torchik.cli import main as torchik_main
from torchik.cli import study

ROOT = Path(__file__).resolve().parents[1]
PLANAR = (ROOT / "urdf" / "planar2r.urdf").read_text()
UR5 = str(ROOT / "urdf" / "ur5.urdf")
FIVE = ",0:1,0:1,0:1,0:1,0:1"
#: A directory no one can create, root included.
UNWRITABLE = "/proc/torchik-no-such-dir/out"


def _urdf(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _assert_one_error_line(code: int, err: str) -> None:
    assert code == 2
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("torchik: error: "), err


@pytest.fixture
def files(tmp_path):
    hostile = tmp_path / "hostile"
    hostile.mkdir()
    a_file = hostile / "a_file"
    a_file.write_text("x")
    return {
        "FILE": str(a_file),
        "ZERO_AXIS": _urdf(hostile, "zero_axis.urdf", PLANAR.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 0"/>', 1)),
        "LO_GT_HI": _urdf(hostile, "lo_gt_hi.urdf",
                          PLANAR.replace('lower="0.0" upper="1.5707963267948966"', 'lower="2.0" upper="1.0"')),
    }


STUDY_CASES = [
    (["--out", "FILE"], "not a directory"),
    (["--out", UNWRITABLE], "cannot write"),
    (["--robot", "ZERO_AXIS"], "--robot"),
    (["--robot", "LO_GT_HI"], "--robot"),
    (["--seed", str(2**70)], "--seed"),
    (["--seed", "-1"], "--seed"),
    (["--seed", "1.5"], "--seed"),
    (["--robot", UR5, "--joint-ranges", "-pi/0:pi/0" + FIVE], "--joint-ranges"),
    (["--robot", UR5, "--joint-ranges", "-1e300:1e300" + FIVE], "--joint-ranges"),
    (["--robot", UR5, "--joint-ranges", "nan:1" + FIVE], "--joint-ranges"),
    (["--input-noise", "inf"], "--input-noise"),
    (["--input-noise", "nan"], "--input-noise"),
    (["--input-noise", "-0.1"], "--input-noise"),
    (["--samples", "3", "--robot", UR5], "--samples"),
    (["--jobs", "0"], "--jobs"),
    (["--models", ""], "--models"),
    (["--models", "RBFN,RBFN"], "duplicate"),
]


@pytest.mark.parametrize("argv, needle", STUDY_CASES, ids=[" ".join(a)[:40] for a, _ in STUDY_CASES])
def test_study_argument_errors(argv, needle, files, tmp_path, capsys):
    out = tmp_path / "out"
    argv = [files.get(a, a) for a in argv]
    code = study.main([*argv, *([] if "--out" in argv else ["--out", str(out)]), "--quick", "--no-progress"])
    err = capsys.readouterr().err
    _assert_one_error_line(code, err)
    assert needle in err
    assert not out.exists() or not any(out.iterdir())


def test_study_too_few_samples_for_a_model(tmp_path, capsys):
    # CP needs 16 samples; the study reports the model's own refusal instead of a traceback.
    code = study.main(["--robot", UR5, "--samples", "10", "--models", "CP", "--quick", "--runs", "1",
                       "--out", str(tmp_path), "--no-progress", "--joint-ranges", "0:1" + FIVE])
    err = capsys.readouterr().err
    _assert_one_error_line(code, err)
    assert "CP" in err and "16" in err


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_study_read_only_out(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        code = study.main(["--out", str(ro), "--quick", "--no-progress"])
        _assert_one_error_line(code, capsys.readouterr().err)
    finally:
        ro.chmod(0o755)


CLI_CASES = [
    (["figures", "--out", "FILE"], "not a directory"),
    (["figures", "--out", UNWRITABLE], "cannot write"),
    (["figures"], "--out"),
    (["data", "--seed", str(2**70)], "--seed"),
    (["data", "--seed", "x"], "--seed"),
    (["data", "--bogus"], "unrecognized"),
    (["bogus"], "invalid choice"),
]


@pytest.mark.parametrize("argv, needle", CLI_CASES, ids=[" ".join(a)[:40] for a, _ in CLI_CASES])
def test_figures_and_data_argument_errors(argv, needle, files, capsys):
    code = torchik_main([files.get(a, a) for a in argv])
    out = capsys.readouterr()
    _assert_one_error_line(code, out.err)
    assert needle in out.err and out.out == ""


def test_console_entry_point_has_no_traceback(files, tmp_path):
    # The real process: the exit status and stderr a shell sees.
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for argv in (["study", "--out", files["FILE"]], ["figures", "--out", files["FILE"]]):
        proc = subprocess.run([sys.executable, "-m", "torchik.cli", *argv], capture_output=True, text=True,
                              env=env, cwd=tmp_path, timeout=300)
        _assert_one_error_line(proc.returncode, proc.stderr)
