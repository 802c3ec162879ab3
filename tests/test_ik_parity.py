"""Backend parity: the compiled (numba) and the torch backend run one algorithm (torchik.ik.spec), so over a grid of
settings they must refine the same seeds and take the same steps, not merely succeed as often.

Every case runs the same float64 targets on both backends of one small solver and requires, target by target and
solution by solution: the same convergence, the same number of seeds refined, the same LM steps, and the same joints
(1e-9 rad or m: the two backends round differently, the branch and the iterates do not). The grid covers full,
position-only and partial masks, ``branches`` (automatic, a cap of 2, none), ``fail_streak`` (0, 1, the default),
``max_solutions``, ``skip_radius``, fewer sources and seeds, twins (none, the default radius, every one), wrist flips (on, off), a redundant arm (``solve``), and ``near`` (the posture
on a redundant target).
"""

import math
from pathlib import Path

import pytest
import torch

from torchik import _numba
from torchik.data import make_dataset
from torchik.ik import PoseIK
from torchik.robots import load_robot

pytestmark = pytest.mark.skipif(not _numba.ENV_ENABLED, reason="numba is not installed (the 'fast' extra)")

URDF = Path(__file__).resolve().parents[1] / "urdf"
ATOL = 1e-9
MASKS = {
    "full": None,
    "position": (1.0, 1.0, 1.0, 0.0, 0.0, 0.0),
    "partial": (1.0, 1.0, 1.0, 1.0, 1.0, 0.0),  # the tool's spin about its z axis free
}


def _ur5_with_continuous_joints(tmp_path):
    """The UR5 with its joints 1, 4 and 6 continuous (wrapped, never clipped)."""
    text = (URDF / "ur5.urdf").read_text()
    for name in ("joint1", "joint4", "joint6"):
        head = f'<joint name="{name}" type="revolute">'
        start = text.index(head)
        limit = text.index("<limit", start)
        text = (text[:start] + head.replace("revolute", "continuous") + text[start + len(head) : limit]
                + text[text.index("/>", limit) + 2 :])
    path = tmp_path / "ur5_continuous.urdf"
    path.write_text(text)
    return load_robot(path)


@pytest.fixture(scope="module")
def arms(tmp_path_factory):
    """``name -> (robot, solver, targets [12, 4, 4], joints near them [12, dof])``: small solvers (128 prototypes, two
    sibling neighbours: a sibling table built in seconds)."""
    robots = {"ur5": load_robot(URDF / "ur5.urdf"), "iiwa14": load_robot(URDF / "iiwa14.urdf"),
              "ur5_continuous": _ur5_with_continuous_joints(tmp_path_factory.mktemp("parity"))}
    out = {}
    for i, (name, robot) in enumerate(robots.items()):
        solver = PoseIK(robot, prototypes=128, samples=1500, seed=0, sibling_neighbours=2).fit()
        theta = make_dataset(robot, sampling="joint", n=12, seed=70 + i).theta
        out[name] = (robot, solver, robot.fk_pose(theta), theta + 0.1)
    return out


def _mask(name):
    values = MASKS[name]
    return None if values is None else torch.tensor(values, dtype=torch.float64)


def _on_both(solver, changes, call):
    """``call(solver)`` on each backend under the settings ``changes``; the solver's settings restored after."""
    settings = solver.settings
    out = {}
    try:
        solver.settings = settings.replace(**changes)
        for backend in ("compiled", "torch"):
            solver.backend = backend
            out[backend] = call(solver)
    finally:
        solver.settings = settings
        solver.backend = "auto"
    return out["compiled"], out["torch"]


def _same(a, b, where):
    assert torch.equal(a.converged, b.converged), where
    assert torch.equal(a.seeds, b.seeds), where
    assert torch.equal(a.iterations, b.iterations), where
    assert torch.equal(a.in_domain, b.in_domain), where
    ok = a.converged
    assert torch.allclose(a.theta[ok], b.theta[ok], rtol=0, atol=ATOL), where
    assert torch.allclose(a.pos_err[ok], b.pos_err[ok], rtol=0, atol=ATOL), where
    assert torch.allclose(a.rot_err[ok], b.rot_err[ok], rtol=0, atol=ATOL), where


SOLVE_GRID = [
    ("ur5", "full", {}),
    ("ur5", "position", {}),
    ("ur5", "partial", {}),
    ("ur5", "full", dict(top_seeds=2, max_seeds=3, restarts=4, max_iter=4)),  # the order's later parts: restarts
    ("iiwa14", "full", {}),
    ("iiwa14", "partial", {}),
    ("ur5_continuous", "full", {}),
    ("ur5_continuous", "position", {}),
]


@pytest.mark.parametrize("name, mask, changes", SOLVE_GRID)
def test_solve_takes_the_same_seeds_and_steps(arms, name, mask, changes):
    _, solver, target, _ = arms[name]
    a, b = _on_both(solver, changes, lambda s: s.solve(target, mask=_mask(mask)))
    assert a.converged.any()
    # the same first converging seed (seeds tried), after the same steps, at the same joints
    _same(a, b, (name, mask, changes))


SOLVE_ALL_GRID = [
    ("ur5", "full", {}, 8),
    ("ur5", "full", {}, 3),
    ("ur5", "full", dict(branches=2), 8),
    ("ur5", "full", dict(branches=1000, fail_streak=0), 8),
    ("ur5", "full", dict(fail_streak=1), 16),
    ("ur5", "full", dict(skip_radius=0.0), 8),
    ("ur5", "full", dict(sibling_sources=2, all_seeds=0), 8),
    ("ur5", "full", dict(twin_radius=0.0, all_seeds=4), 8),  # no twins, ordinary seeds after the siblings
    ("ur5", "full", dict(twin_radius=3.0, fail_streak=0), 16),  # every twin tried
    ("ur5", "full", dict(wrist_flips=False, sibling_sources=2), 8),
    ("ur5", "full", dict(twin_radius=0.0, sibling_sources=1, fail_streak=0), 16),  # flips without twins
    ("ur5", "position", {}, 4),
    ("ur5", "partial", dict(fail_streak=1, branches=2), 8),  # neither rule applies to a partial target
    ("ur5_continuous", "full", dict(fail_streak=1), 8),
]


@pytest.mark.parametrize("name, mask, changes, slots", SOLVE_ALL_GRID)
def test_solve_all_takes_the_same_seeds_and_steps(arms, name, mask, changes, slots):
    _, solver, target, _ = arms[name]
    a, b = _on_both(solver, changes, lambda s: s.solve_all(target, max_solutions=slots, mask=_mask(mask)))
    assert a.converged.shape == b.converged.shape and a.converged.any()
    # the same search: the same seeds refined (skips, matching and stops alike), the same solutions in the same
    # order, each after the same steps
    _same(a, b, (name, mask, changes, slots))


@pytest.mark.parametrize("name, mask", [("ur5", "full"), ("ur5", "position")])
def test_near_takes_the_same_branch_and_posture(arms, name, mask):
    """``near``: the solution nearest to the given joints, and on a redundant target (a position: 6 joints for 3
    components) the posture steps towards them."""
    _, solver, target, q = arms[name]
    a, b = _on_both(solver, {}, lambda s: s.solve(target, mask=_mask(mask), near=q))
    assert a.converged.any()
    assert torch.equal(a.converged, b.converged)
    assert torch.allclose(a.theta[a.converged], b.theta[a.converged], rtol=0, atol=1e-8)
    gap = torch.remainder(a.theta - q + math.pi, 2 * math.pi) - math.pi
    assert (gap.abs().amax(-1)[a.converged] < math.pi).all()
