"""Every ``torchik`` command ends the same way: exit status 2 and one ``torchik: error: ...`` line for a usage or value
error, 130 and one ``torchik: interrupted`` line after Ctrl-C (a ``KeyboardInterrupt`` raised where the command's
work runs), with no traceback."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from torchik.cli import main
from torchik.cli.common import UsageError, run

ROOT = Path(__file__).resolve().parents[1]
UR5 = str(ROOT / "urdf" / "ur5.urdf")


def _interrupt(*args, **kwargs):
    raise KeyboardInterrupt


def _one_line(err: str) -> str:
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_run_maps_each_ending_to_its_status(capsys):
    def raising(exc):
        def body():
            raise exc
        return body

    assert run(lambda: 0) == 0
    assert run(raising(SystemExit(None))) == 0  # --help
    assert run(raising(SystemExit(3))) == 3
    assert run(raising(SystemExit("gone"))) == 1 and capsys.readouterr().err == "gone\n"
    assert run(raising(UsageError("--x: bad"))) == 2
    assert _one_line(capsys.readouterr().err) == "torchik: error: --x: bad"
    for exc in (ValueError, TypeError, OSError):
        assert run(raising(exc("load: pass end_link\n  now")), ["--end-link"]) == 2
        assert _one_line(capsys.readouterr().err) == "torchik: error: load: pass --end-link now"
    assert run(raising(KeyboardInterrupt())) == 130
    assert _one_line(capsys.readouterr().err) == "torchik: interrupted"
    assert run(raising(KeyboardInterrupt("the cells are kept"))) == 130
    assert _one_line(capsys.readouterr().err) == "torchik: interrupted: the cells are kept"
    with pytest.raises(RuntimeError):  # a bug is not the user's mistake: its traceback stays
        run(raising(RuntimeError("bug")))


def test_ctrl_c_in_ik_fit(tmp_path, monkeypatch, capsys):
    from torchik.ik import PoseIK

    monkeypatch.setattr(PoseIK, "fit", _interrupt)
    assert main(["ik", "fit", "--robot", UR5, "--samples", "100", "--out", str(tmp_path / "a.pt")]) == 130
    assert _one_line(capsys.readouterr().err) == "torchik: interrupted"
    assert not any(tmp_path.iterdir())


def test_ctrl_c_in_calibrate(tmp_path, monkeypatch, capsys):
    import torchik.calibration

    monkeypatch.setattr(torchik.calibration, "read_measurements", _interrupt)
    argv = ["calibrate", "--robot", "puma560", "--data", str(tmp_path / "m.csv"), "--out", str(tmp_path / "c.pt")]
    assert main(argv) == 130
    assert _one_line(capsys.readouterr().err) == "torchik: interrupted"


def test_ctrl_c_in_data(monkeypatch, capsys):
    import torchik.data

    monkeypatch.setattr(torchik.data, "make_dataset", _interrupt)
    assert main(["data"]) == 130
    assert _one_line(capsys.readouterr().err) == "torchik: interrupted"


def test_ctrl_c_in_study_says_what_is_kept(tmp_path, monkeypatch, capsys):
    from torchik.study import runner

    monkeypatch.setattr(runner, "run_study", _interrupt)
    assert main(["study", "--quick", "--no-progress", "--out", str(tmp_path)]) == 130
    assert _one_line(capsys.readouterr().err) == (
        f"torchik: interrupted: the cells fitted so far are kept under {str(tmp_path)!r}; the same command resumes "
        "from them")


def test_ctrl_c_in_a_lightning_fit(tmp_path, monkeypatch, capsys):
    # Lightning catches the KeyboardInterrupt itself, ignores SIGINT for its shutdown and calls sys.exit(1).
    from torchik.lightning.task import LocalModelTask

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(LocalModelTask, "training_step", _interrupt)
    handler = signal.getsignal(signal.SIGINT)
    code = main(["fit", "--config", str(ROOT / "configs" / "planar2r" / "lwr.yaml"), "--trainer.logger", "false",
                 "--trainer.enable_progress_bar", "false", "--trainer.enable_checkpointing", "false"])
    assert code == 130
    assert _one_line(capsys.readouterr().err) == "torchik: interrupted"
    assert signal.getsignal(signal.SIGINT) is handler
