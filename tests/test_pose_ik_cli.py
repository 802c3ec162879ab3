"""``torchik ik fit``: end to end on a small sample, and one error line with exit status 2 for bad arguments."""

from pathlib import Path

import pytest
import torch

from torchik.cli import main
from torchik.ik import PoseIK
from torchik.robots import load_robot

UR5 = str(Path(__file__).resolve().parents[1] / "urdf" / "ur5.urdf")


def test_ik_fit_prints_success_tolerances_timings_and_saves(tmp_path, capsys):
    out = tmp_path / "ur5.pt"
    code = main(["ik", "fit", "--robot", UR5, "--samples", "3000", "--test", "20", "--out", str(out)])
    text = capsys.readouterr().out
    assert code == 0
    assert "held-out success" in text and "tolerance 1e-06 m, 1e-06 rad" in text
    assert "us/query at batch 20" in text and "warm" in text and "fit" in text
    solver = PoseIK.load(out, load_robot(UR5))
    assert solver.feature_.shape[1] == 9 and solver.theta_.shape[1] == 6
    # an existing file is replaced only with --overwrite
    again = ["ik", "fit", "--robot", UR5, "--samples", "3000", "--test", "5", "--out", str(out)]
    assert main(again) == 2 and "--overwrite" in capsys.readouterr().err
    assert main([*again, "--overwrite", "--backend", "torch"]) == 0


@pytest.mark.parametrize(
    "args, match",
    [
        (["fit", "--robot", "nowhere.urdf", "--out", "{tmp}/a.pt"], "neither a shipped robot"),
        (["fit", "--robot", UR5, "--samples", "0", "--out", "{tmp}/a.pt"], "--samples"),
        (["fit", "--robot", UR5, "--samples", "ten", "--out", "{tmp}/a.pt"], "invalid int"),
        (["fit", "--robot", UR5, "--seed", str(2**70), "--out", "{tmp}/a.pt"], "--seed"),
        (["fit", "--robot", UR5, "--out", "{tmp}"], "is a directory"),
        (["fit", "--robot", UR5, "--out", "{tmp}/missing/a.pt"], "does not exist"),
        (["fit", "--robot", UR5, "--end-link", "hand", "--out", "{tmp}/a.pt"], "hand"),
        (["fit", "--robot", UR5], "--out"),
        (["solve"], "invalid choice"),
        ([], "required"),
        (["fit", "--robot", UR5, "--samples", "5", "--out", "{tmp}/a.pt"], "n_samples"),
        (["fit", "--robot", UR5, "--samples", str(10**12), "--out", "{tmp}/a.pt"], "exceeds the limit"),
        (["fit", "--robot", UR5, "--backend", "gpu", "--out", "{tmp}/a.pt"], "invalid choice"),
    ],
)
def test_ik_argument_errors_are_one_line(tmp_path, capsys, args, match):
    code = main(["ik", *[a.replace("{tmp}", str(tmp_path)) for a in args]])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("torchik: error:") and err.count("\n") == 1 and match in err
    assert "Traceback" not in err
