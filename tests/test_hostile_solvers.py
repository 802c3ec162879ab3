"""Adversarial cases for the pose solvers, their files, the CLI's generic behaviour and progress (issue 30).

Answers are compared bit for bit with the parent process's; file checks edit one field of a saved file and expect
``load`` to refuse it with a ``ValueError`` naming the problem.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as tmp

from torchik import _numba
from torchik.data import make_dataset
from torchik.ik import PoseIK
from torchik.robots import load_robot

ROOT = Path(__file__).resolve().parents[1]
needs_numba = pytest.mark.skipif(not _numba.ENV_ENABLED, reason="numba is not installed (the 'fast' extra)")
BACKENDS = [pytest.param("compiled", marks=needs_numba), "torch"]


@pytest.fixture(scope="module")
def tiny():
    """A small UR5 solver (fitted in seconds) and four reachable targets."""
    robot = load_robot(ROOT / "urdf" / "ur5.urdf")
    solver = PoseIK(robot, prototypes=64, samples=600, seed=0).fit()
    theta = make_dataset(robot, sampling="joint", n=4, seed=5).theta
    return robot, solver, robot.fk_pose(theta)


def _solve(payload):
    solver, backend, target = payload
    solver.backend = backend
    return solver.solve(target).theta


def _answers(solver: PoseIK, backend: str, target: torch.Tensor) -> torch.Tensor:
    solver.backend = backend
    return solver.solve(target).theta.clone()


@pytest.mark.parametrize("backend", BACKENDS)
def test_share_memory_keeps_the_answers(tiny, backend):
    robot, _, target = tiny
    solver = PoseIK(robot, prototypes=64, samples=600, seed=0).fit()
    before = _answers(solver, backend, target)
    solver.share_memory()
    assert all(b.is_shared() for b in solver.buffers())
    assert torch.equal(_answers(solver, backend, target), before)
    assert torch.equal(_answers(solver, backend, target[:1]), before[:1])   # the batch-1 path too


def _backends() -> list[str]:
    return ["compiled", "torch"] if _numba.ENV_ENABLED else ["torch"]


@pytest.mark.parametrize("method", ["spawn", "forkserver"])
def test_process_pools_answer_like_the_parent(tiny, method):
    robot, _, target = tiny
    solver = PoseIK(robot, prototypes=64, samples=600, seed=0).fit()
    before = {b: _answers(solver, b, target) for b in _backends()}
    jobs = [(solver, b, target[i : i + 2]) for b in _backends() for i in (0, 2)]
    with multiprocessing.get_context(method).Pool(1) as pool:   # one process, both backends
        child = iter(pool.map(_solve, jobs))
    for b in _backends():
        assert torch.equal(torch.cat([next(child), next(child)]), before[b]), b
        assert torch.equal(_answers(solver, b, target), before[b]), b          # the parent after pickling


def test_torch_multiprocessing_answers_like_the_parent(tiny):
    robot, _, target = tiny
    solver = PoseIK(robot, prototypes=64, samples=600, seed=0).fit()
    before = {b: _answers(solver, b, target) for b in _backends()}
    jobs = [(solver, b, target[i : i + 1]) for b in _backends() for i in range(4)]
    with tmp.get_context("spawn").Pool(2) as pool:        # ForkingPickler: the parent's tensors move to shared memory
        child = iter(pool.map(_solve, jobs))
    for b in _backends():
        assert torch.equal(torch.cat([next(child) for _ in range(4)]), before[b]), b
        assert torch.equal(_answers(solver, b, target), before[b]), b


# ---------------------------------------------------------------------------------------------- solver files
def _edited_settings():
    from torchik.ik import IKSettings

    for key, value in IKSettings().to_dict().items():
        if isinstance(value, bool):
            yield key, not value
        elif isinstance(value, int):
            yield key, value + 1
        elif isinstance(value, float):
            yield key, value * 2 + 0.5
        else:
            yield key, None


@pytest.fixture(scope="module")
def saved(tiny, tmp_path_factory):
    robot, solver, _ = tiny
    path = tmp_path_factory.mktemp("files") / "ur5.pt"
    solver.save(path)
    return robot, path


def _load_edited(saved, tmp_path, edit) -> None:
    robot, path = saved
    state = torch.load(path, weights_only=True)
    edit(state)
    bad = tmp_path / "edited.pt"
    torch.save(state, bad)
    PoseIK.load(bad, robot)


@pytest.mark.parametrize("key,value", list(_edited_settings()))
def test_every_edited_setting_is_refused(saved, tmp_path, key, value):
    with pytest.raises(ValueError, match="corrupted: its settings, seed.*do not match its state digest"):
        _load_edited(saved, tmp_path, lambda s: s["settings"].__setitem__(key, value))


@pytest.mark.parametrize("key,value", [("seed", 1), ("prototypes", 65), ("samples", 601), ("robot", "puma560"),
                                       ("collision_digest", "0" * 64)])
def test_an_edited_seed_or_size_is_refused(saved, tmp_path, key, value):
    with pytest.raises(ValueError, match="do not match its state digest"):
        _load_edited(saved, tmp_path, lambda s: s.__setitem__(key, value))


def test_the_loose_tolerance_of_the_issue_is_refused(saved, tmp_path):
    with pytest.raises(ValueError, match="state digest"):
        _load_edited(saved, tmp_path, lambda s: s["settings"].__setitem__("tol", 0.5))


def test_a_removed_state_digest_is_refused(saved, tmp_path):
    with pytest.raises(ValueError, match="state digest"):
        _load_edited(saved, tmp_path, lambda s: s.pop("state_digest"))


# ---------------------------------------------------------------------------------------------- edges
def test_an_empty_path_is_an_empty_path_solution(tiny):
    robot, solver, target = tiny
    q0 = torch.zeros(robot.dof, dtype=torch.float64)
    path = solver.solve_path(target[:0], q0)
    assert path.theta.shape == (0, robot.dof) and path.jump.shape == (0,) and path.converged.dtype == torch.bool
    batch = solver.solve_path(target[None, :0].expand(3, 0, 4, 4), q0)   # three empty paths
    assert batch.theta.shape == (3, 0, robot.dof) and batch.seeds.shape == (3, 0)
    with pytest.raises(ValueError, match="q0"):
        solver.solve_path(target[:0], torch.zeros(robot.dof + 1, dtype=torch.float64))   # q0 is still checked


@pytest.mark.parametrize("call", ["near", "target", "q0", "solve_all", "position"])
def test_a_meta_tensor_is_one_clear_error(tiny, call):
    robot, solver, target = tiny
    q = torch.zeros(4, robot.dof, dtype=torch.float64)
    meta = {"near": lambda: solver.solve(target, near=q.to("meta")),
            "target": lambda: solver.solve(target.to("meta")),
            "q0": lambda: solver.solve_path(target, q[0].to("meta")),
            "solve_all": lambda: solver.solve_all(target.to("meta")),
            "position": lambda: solver.solve(target[:, :3, 3].to("meta"))}[call]
    with pytest.raises(ValueError, match="'meta' tensor, which holds no values"):
        meta()


@pytest.mark.parametrize("call", ["refine theta0", "refine target", "refine_pose theta0", "refine_pose target"])
def test_the_refinements_refuse_a_meta_tensor(call):
    from torchik.ik import refine, refine_pose

    robot = load_robot("puma560")
    theta = torch.zeros(2, 6, dtype=torch.float64)
    pose = robot.fk_pose(theta)
    x = pose[..., :3, 3]
    meta = {"refine theta0": lambda: refine(robot, theta.to("meta"), x),
            "refine target": lambda: refine(robot, theta, x.to("meta")),
            "refine_pose theta0": lambda: refine_pose(robot, theta.to("meta"), pose),
            "refine_pose target": lambda: refine_pose(robot, theta, pose.to("meta"))}[call]
    with pytest.raises(ValueError, match="'meta' tensor, which holds no values"):
        meta()


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a second device (CUDA)")
def test_near_on_another_device_than_the_targets_is_one_clear_error(tiny):
    robot, solver, target = tiny
    with pytest.raises(ValueError, match="near is on cuda.*targets are on cpu"):
        solver.solve(target, near=torch.zeros(robot.dof, dtype=torch.float64, device="cuda"))


# ---------------------------------------------------------------------------------------------- the command line
def _cli(*args: str, cwd: Path = ROOT, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "torchik.cli", *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize("argv,flag", [
    (["study", "--output", "x"], "--output"),
    (["study", "--robot", "planar2r", "--out", "x", "--outt", "y"], "--outt"),
    (["ik", "fit", "--robot", "ur5", "--output", "x"], "--output"),
    (["ik", "fit", "--rob", "ur5", "--out", "x"], "--rob"),          # no abbreviations
    (["ik", "--bogus", "fit"], "--bogus"),
    (["--nope"], "--nope"),
])
def test_an_unknown_flag_is_reported_as_unknown(argv, flag):
    from torchik.cli import main

    proc = _cli(*argv)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.splitlines() == [proc.stderr.strip()] and f"unrecognized arguments: {flag}" in proc.stderr
    assert "required" not in proc.stderr
    assert main(argv) == 2


def test_a_negative_number_is_a_value_not_a_flag(capsys):
    from torchik.cli import main

    assert main(["ik", "fit", "--robot", "ur5", "--out", "x.pt", "--test", "-5"]) == 2
    assert "--test: must be in [1, 1000000], got -5" in capsys.readouterr().err


def test_shipped_arms_load_by_name_from_any_directory(tmp_path):
    code = ("from torchik.robots import load_robot; "
            "print(*(f'{n}:{load_robot(n).dof}' for n in ('ur5', 'iiwa14', 'puma560')))")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.stdout.split() == ["ur5:6", "iiwa14:7", "puma560:6"], proc.stderr
    by_file = load_robot(ROOT / "urdf" / "ur5.urdf")
    q = torch.linspace(-1, 1, 6, dtype=torch.float64)
    assert torch.equal(load_robot("ur5").fk_pose(q), by_file.fk_pose(q))


def test_ik_fit_takes_a_shipped_name_and_is_quiet_with_quiet(tmp_path):
    proc = _cli("ik", "fit", "--robot", "ur5", "--samples", "600", "--test", "5", "--quiet", "--out", "s.pt",
                cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "" and "saved to s.pt" in proc.stdout and (tmp_path / "s.pt").is_file()
    shown = _cli("ik", "fit", "--robot", "ur5", "--samples", "600", "--test", "5", "--out", "t.pt", cwd=tmp_path)
    assert shown.stderr.splitlines()[:2] == ["PoseIK.fit ur5: 0/2 stages", "PoseIK.fit ur5: 2/2 stages (seed tables)"]


@pytest.mark.parametrize("delay", [0.5, 2.0, 4.0])
def test_ctrl_c_during_ik_fit_is_one_line_and_130_with_nothing_written(tmp_path, delay):
    """SIGINT at several moments (importing, fitting, testing): one line, exit 130, no report, no file; an interrupt
    inside a third-party import (a half-initialised numpy) must not come back as an unrelated traceback."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "torchik.cli", "ik", "fit", "--robot", "iiwa14", "--samples",
                             "50000", "--out", "never.pt"], cwd=tmp_path, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    time.sleep(delay)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    if proc.returncode == -signal.SIGINT and "Traceback" in err and "runpy" in err:
        pytest.skip("the signal came before Python had imported torchik.cli (Python's own startup)")
    assert proc.returncode == 130, err
    assert err.splitlines()[-1] == "torchik: interrupted" and "Traceback" not in err
    assert out == "" and not any(tmp_path.iterdir())


# ---------------------------------------------------------------------------------------------- progress
def test_progress_lines_off_a_terminal_and_nothing_when_disabled():
    import io

    from torchik._progress import Progress

    out = io.StringIO()
    with Progress(3, "job", unit="run", file=out, every_s=3600) as bar:
        for _ in range(3):
            bar.update(1, "cell")
    lines = out.getvalue().splitlines()
    assert lines[:2] == ["job: 0/3 runs", "job: 3/3 runs (cell)"] and lines[2].startswith("job: done in ")
    quiet = io.StringIO()
    with Progress(3, "job", enabled=False, file=quiet) as bar:
        bar.update(3)
    assert quiet.getvalue() == ""


def test_progress_is_a_bar_on_a_terminal():
    import io

    from torchik._progress import Progress

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    out = Terminal()
    with Progress(4, "job", file=out) as bar:
        bar.update(4)
    assert out.getvalue().startswith("\rjob:") and "0/4 steps" not in out.getvalue()   # tqdm's, not the lines


def test_the_library_is_quiet_by_default(tiny, capfd):
    robot = tiny[0]
    PoseIK(robot, prototypes=32, samples=300, seed=0).fit()
    assert capfd.readouterr().err == ""
    PoseIK(robot, prototypes=32, samples=300, seed=0).fit(progress=True)
    assert "PoseIK.fit ur5: 2/2 stages" in capfd.readouterr().err
