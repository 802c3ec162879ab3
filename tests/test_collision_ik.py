"""Collision-aware IK: ``PoseIK(robot, collision=model)`` on the Panda (7 joints) and the UR5 (6R) with their meshes.

Success (against coal): on targets made from configurations that coal finds free, ``solve(T, scene=...)`` returns an
answer that reaches the target and that coal finds free on at least 99 %. The rest checks the contract against
the model's own queries: clearances, ``converged``, ``solve_all``, ``solve_path``, the file, the errors, and that a
solver without a model answers as before.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from torchik.collision import Scene
from torchik.collision import ik as collision_ik
from torchik.ik import PoseIK

sys.path.insert(0, str(Path(__file__).parent))
from test_collision_coal import ROBOTS, build  # noqa: E402  (the same arms, meshes, pairs and scene)

TARGETS = 100


def _configs(robot, n, seed):
    lower, upper = robot.joint_limits.unbind(-1)
    gen = torch.Generator().manual_seed(seed)
    return lower + (upper - lower) * torch.rand(n, robot.dof, generator=gen, dtype=torch.float64)


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def arm(request):
    robot, model, scene = build(request.param)
    # test-size settings: no sibling table (a minute to build), 64 ordinary seeds for every branch of a 6R pose
    options = {"prototypes": 1024, "seed": 0, "sibling_sources": 0, "all_seeds": 64}
    plain = PoseIK(robot, **options).fit()
    solver = PoseIK(robot, collision=model, **options).fit()
    return robot, model, scene, plain, solver


def test_solve_with_a_scene_is_free_where_coal_says_so(arm):
    coal = pytest.importorskip("coal", reason="coal is not installed (pip install 'torchik[test]')")
    del coal
    from test_collision_coal import CoalWorld

    robot, model, scene, plain, solver = arm
    world = CoalWorld(robot, model, Path(__file__).parent / "data" / "collision" / ROBOTS[robot.name][0])
    theta = _configs(robot, 6 * TARGETS, seed=11)
    theta = theta[torch.from_numpy(~world.collide(theta, 0.0))][:TARGETS]
    assert len(theta) == TARGETS
    target = robot.fk_pose(theta)
    sol = solver.solve(target, scene=scene)
    reached = (sol.pos_err <= solver.settings.tol) & (sol.rot_err <= solver.settings.rot_tol)
    ok = reached.numpy() & ~world.collide(sol.theta, 0.0)
    before = plain.solve(target)
    hits = int(world.collide(before.theta, 0.0).sum())
    print(f"{robot.name}: coal-free answers {ok.mean():.3f} (called free {sol.converged.double().mean():.3f}); "
          f"plain solve collides on {hits}/{TARGETS}")
    assert ok.mean() >= 0.99
    assert hits > 0  # the plain answers do collide: the search had work to do
    torch.testing.assert_close(sol.clearance, model.distance(sol.theta, scene), atol=0, rtol=0)
    assert torch.equal(sol.converged, (sol.pos_err <= solver.settings.tol) & (sol.rot_err <= solver.settings.rot_tol)
                       & (sol.clearance > 0))


def _free_targets(robot, model, scene, n, seed):
    theta = _configs(robot, 8 * n, seed)
    return theta[~model.in_collision(theta, scene)][:n]


def test_without_a_model_answers_as_before_and_refuses_a_scene(arm):
    robot, model, scene, plain, solver = arm
    target = robot.fk_pose(_free_targets(robot, model, scene, 20, seed=3))
    before = plain.solve(target)
    assert before.clearance is None and len(before) == 8
    with pytest.raises(ValueError, match="scene needs a collision model"):
        plain.solve(target, scene=scene)
    with pytest.raises(ValueError, match="margin needs a collision model"):
        plain.solve_all(target, margin=0.1)
    # with a model, a free plain answer is the answer
    sol = solver.solve(target)
    keep = before.converged & (model.distance(before.theta) > 0)
    assert keep.sum() >= 15
    assert torch.equal(sol.theta[keep], before.theta[keep])


def test_errors(arm):
    robot, model, scene, plain, solver = arm
    target = robot.fk_pose(_configs(robot, 2, seed=4))
    with pytest.raises(TypeError, match="collision must be a torchik.collision.CollisionModel"):
        PoseIK(robot, collision="model")
    other = build("ur5" if robot.name == "panda" else "panda")[1] if robot.name == "panda" else None
    if other is not None:
        with pytest.raises(ValueError, match="collision model was built for"):
            PoseIK(robot, collision=other)
    with pytest.raises(ValueError, match="margin must be"):
        solver.solve(target, scene=scene, margin=-0.01)
    with pytest.raises(ValueError, match="scene has dtype"):
        solver.solve(target, scene=scene.to("cpu", torch.float32))
    with pytest.raises(TypeError, match="scene must be a torchik.collision.Scene"):
        solver.solve(target, scene=[scene])


def test_margin_and_solve_all_clearance(arm):
    robot, model, scene, plain, solver = arm
    target = robot.fk_pose(_free_targets(robot, model, scene, 20, seed=5))
    sol = solver.solve(target, scene=scene, margin=0.01)
    assert (sol.clearance[sol.converged] > 0.01).all() and sol.converged.double().mean() >= 0.8
    every = solver.solve_all(target, scene=scene, max_solutions=8)
    ref = plain.solve_all(target, max_solutions=8)
    torch.testing.assert_close(every.theta, ref.theta, equal_nan=True, atol=0, rtol=0)
    valid = ref.converged
    assert torch.isnan(every.clearance[~valid]).all()
    torch.testing.assert_close(every.clearance[valid], model.distance(ref.theta[valid], scene), atol=0, rtol=0)
    assert torch.equal(every.converged, valid & (every.clearance > 0))
    assert (valid & ~every.converged).any()  # some solutions collide


def test_null_space_moves_off_contact_on_the_target(arm):
    robot, model, scene, plain, solver = arm
    if robot.dof <= 6:
        pytest.skip("a 6R pose has no null space")
    theta = _configs(robot, 400, seed=6)
    d = model.distance(theta, scene)
    theta, d = theta[(d < 0) & (d > -0.02)][:20], d[(d < 0) & (d > -0.02)][:20]
    goal = robot.fk_pose(theta)
    mask = torch.ones(len(theta), 6, dtype=torch.float64)
    zeros = torch.zeros(len(theta), dtype=torch.float64)
    out, _, pe, re, clear = collision_ik._push(solver, theta.clone(), goal, mask, d.clone(), zeros.clone(),
                                               zeros.clone(), scene, 0.0)
    torch.testing.assert_close(clear, model.distance(out, scene), atol=0, rtol=0)
    assert (clear >= d).all() and (clear > 0).double().mean() >= 0.5
    moved = clear > d
    err = (robot.fk_pose(out[moved]) - goal[moved]).abs().amax((-1, -2))
    assert (err < 1e-5).all() and (pe[moved] <= solver.settings.tol).all()


def test_path_flags_collisions(arm):
    robot, model, scene, plain, solver = arm
    a, b = _free_targets(robot, model, scene, 2, seed=7)
    s = torch.linspace(0, 1, 12, dtype=torch.float64)[:, None]
    path = robot.fk_pose(a + s * (b - a))
    sol = solver.solve_path(path, a, scene=scene)
    assert sol.collision.shape == (12,) and sol.clearance.shape == (12,)
    torch.testing.assert_close(sol.clearance, model.distance(sol.theta, scene), atol=0, rtol=0)
    assert torch.equal(sol.collision, ~(sol.clearance > 0))
    assert torch.equal(sol.converged, (sol.pos_err <= solver.settings.tol) & ~sol.collision)
    assert plain.solve_path(path, a).collision is None


def test_file_keeps_the_model_under_the_digest(arm, tmp_path):
    robot, model, scene, plain, solver = arm
    solver.save(tmp_path / "s.pt")
    back = PoseIK.load(tmp_path / "s.pt", robot)
    assert back.collision.to_dict() == model.to_dict()
    assert PoseIK.load(_saved(plain, tmp_path / "p.pt"), robot).collision is None
    state = torch.load(tmp_path / "s.pt", weights_only=True)
    state["collision"]["spheres"][model.link_names_[0]][0][3] = 0.0
    torch.save(state, tmp_path / "t.pt")
    with pytest.raises(ValueError, match="collision model does not match its digest"):
        PoseIK.load(tmp_path / "t.pt", robot)


def _saved(solver, path):
    solver.save(path)
    return path


def test_plot_cover_draws_every_sphere_and_the_scene(arm):
    pytest.importorskip("matplotlib")
    from torchik.collision.plot import plot_cover

    robot, model, scene, _, _ = arm
    fig = plot_cover(model, torch.zeros(robot.dof, dtype=torch.float64), scene)
    ax = fig.axes[0]
    spheres = sum(len(s) for s in model.spheres_.values())
    assert len(ax.collections) == spheres + len(scene.box_pos) + len(scene.halfspaces)
    with pytest.raises(ValueError, match="theta must have shape"):
        plot_cover(model, torch.zeros(robot.dof + 1, dtype=torch.float64))
