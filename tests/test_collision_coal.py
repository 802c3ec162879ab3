"""The covers against coal (the FCL successor) on the URDFs' own meshes: sound and tight.

Sound: no configuration that coal finds in collision (the meshes, the same link pairs, a floor and boxes) is
called free. Tight: of the configurations coal finds free with a 2 cm security margin, at least 98 % are called
free. ``scripts/bench_collision.py`` runs the same check on 10 000 configurations and times both.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from torchik.collision import CollisionModel, Scene
from torchik.collision.urdf import read_tree
from torchik.robots import load_robot

coal = pytest.importorskip("coal", reason="coal is not installed (pip install 'torchik[test]')")

DATA = Path(__file__).parent / "data" / "collision"
ROBOTS = {
    "ur5": ("example-robot-data/robots/ur_description/urdf/ur5_robot.urdf",
            "ur5_test.srdf", "tool0"),
    "panda": ("example-robot-data/robots/panda_description/urdf/panda.urdf",
              "example-robot-data/robots/panda_description/srdf/panda.srdf", "panda_hand_tcp"),
}
SAMPLES = 300


def _pose(rot, pos):
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rot, pos
    return t


def scene_boxes():
    """Two boxes in the workspace, (size, pose) pairs; the floor is 3 cm below the base (at 2 cm the 2 cm margin
    would always touch the base link, which stands on it)."""
    return [
        (np.array([0.3, 0.3, 0.4]), _pose(np.eye(3), [0.5, 0.2, 0.2])),
        (np.array([0.2, 0.6, 0.1]), _pose(np.array([[0.8, -0.6, 0], [0.6, 0.8, 0], [0, 0, 1]]), [-0.3, -0.4, 0.5])),
    ]


def build(name):
    urdf, srdf, end = ROBOTS[name]
    robot = load_robot(DATA / urdf, end_link=end)
    model = CollisionModel.from_urdf(robot, DATA / urdf, package_dirs=[DATA], srdf=DATA / srdf)
    scene = Scene().add_halfspace([0.0, 0.0, 1.0], -0.03)
    for size, pose in scene_boxes():
        scene.add_box(size, torch.as_tensor(pose))
    return robot, model, scene


class CoalWorld:
    """The same meshes, pairs and obstacles in coal, placed by the model's link frames."""

    def __init__(self, robot, model, urdf):
        tree = read_tree(Path(urdf), (DATA,))
        self.model = model
        self.links = model.link_names_
        self.geoms = {}
        for link in self.links:
            shapes = tree.shapes[link]
            assert all(s.kind == "mesh" for s in shapes)
            offsets = np.cumsum([0] + [len(s.vertices) for s in shapes])
            bvh = coal.BVHModelOBBRSS()
            bvh.beginModel(0, 0)
            bvh.addVertices(np.ascontiguousarray(np.vstack([s.vertices for s in shapes])))
            faces = np.vstack([s.faces + o for s, o in zip(shapes, offsets)])
            bvh.addTriangles(np.ascontiguousarray(faces, dtype=np.int64))
            bvh.endModel()
            self.geoms[link] = bvh
        self.obstacles = [(coal.Halfspace(np.array([0.0, 0.0, 1.0]), -0.03), np.eye(4))]
        self.obstacles += [(coal.Box(*size), pose) for size, pose in scene_boxes()]

    def link_poses(self, theta):
        from torchik.collision import _torch

        arrays = self.model._tensors(torch.float64, torch.device("cpu"))
        rot, pos = _torch.frames(arrays, theta)
        out = []
        for b in range(len(theta)):
            poses = {}
            for link in self.links:
                f, rel = self.model.anchors_[link]
                poses[link] = _pose(rot[b, f].numpy(), pos[b, f].numpy()) @ rel
            out.append(poses)
        return out

    def collide(self, theta, margin):
        request = coal.CollisionRequest()
        request.security_margin = margin
        hits = []
        for poses in self.link_poses(theta):
            tf = {k: coal.Transform3s(p[:3, :3].copy(), p[:3, 3].copy()) for k, p in poses.items()}
            hit = False
            for a, b in self.model.pairs_:
                if coal.collide(self.geoms[a], tf[a], self.geoms[b], tf[b], request, coal.CollisionResult()):
                    hit = True
                    break
            for geom, pose in [] if hit else self.obstacles:
                t = coal.Transform3s(pose[:3, :3].copy(), pose[:3, 3].copy())
                if any(coal.collide(self.geoms[k], tf[k], geom, t, request, coal.CollisionResult())
                       for k in self.links):
                    hit = True
                    break
            hits.append(hit)
        return np.array(hits)

    def clearance(self, theta):
        """Least mesh distance over the pairs and the obstacles (coal.distance), per configuration."""
        request = coal.DistanceRequest()
        out = []
        for poses in self.link_poses(theta):
            tf = {k: coal.Transform3s(p[:3, :3].copy(), p[:3, 3].copy()) for k, p in poses.items()}
            best = np.inf
            for a, b in self.model.pairs_:
                result = coal.DistanceResult()
                best = min(best, coal.distance(self.geoms[a], tf[a], self.geoms[b], tf[b], request, result))
            for geom, pose in self.obstacles:
                t = coal.Transform3s(pose[:3, :3].copy(), pose[:3, 3].copy())
                for k in self.links:
                    best = min(best, coal.distance(self.geoms[k], tf[k], geom, t, request, coal.DistanceResult()))
            out.append(best)
        return np.array(out)


@pytest.fixture(scope="module", params=sorted(ROBOTS))
def world(request):
    robot, model, scene = build(request.param)
    return robot, model, scene, CoalWorld(robot, model, DATA / ROBOTS[request.param][0])


def _configs(robot, n, seed):
    lower, upper = robot.joint_limits.unbind(-1)
    gen = torch.Generator().manual_seed(seed)
    return lower + (upper - lower) * torch.rand(n, robot.dof, generator=gen, dtype=torch.float64)


def test_link_frames_end_in_the_robots_end_pose(world):
    from torchik.collision import _torch

    robot, model, _, _ = world
    theta = _configs(robot, 20, seed=5)
    rot, pos = _torch.frames(model._tensors(torch.float64, torch.device("cpu")), theta)
    pose = robot.fk_pose(theta)
    torch.testing.assert_close(rot[:, -1], pose[:, :3, :3], atol=1e-12, rtol=0)
    torch.testing.assert_close(pos[:, -1], pose[:, :3, 3], atol=1e-12, rtol=0)


def test_every_mesh_vertex_is_inside_the_cover(world):
    _, model, _, coal_world = world
    tree = read_tree(DATA / ROBOTS[model.robot.name][0], (DATA,))
    for link in model.link_names_:
        s = model.spheres_[link]
        for shape in tree.shapes[link]:
            gap = np.linalg.norm(shape.vertices[:, None] - s[None, :, :3], axis=-1) - s[None, :, 3]
            assert gap.min(1).max() <= 0, link
        assert model.inflation_[link] <= model.budget


def test_sound_and_tight_against_coal(world):
    robot, model, scene, coal_world = world
    theta = _configs(robot, SAMPLES, seed=1)
    ours = model.in_collision(theta, scene).numpy()
    truth = coal_world.collide(theta, 0.0)
    assert truth.any() and (~truth).any()  # both outcomes occur, so the check has teeth
    assert not (truth & ~ours).any(), f"{int((truth & ~ours).sum())} coal collisions called free"
    free_by_margin = ~coal_world.collide(theta, 0.02)
    assert free_by_margin.sum() >= 20
    share = (~ours[free_by_margin]).mean()
    print(f"{model.robot.name}: coal collisions {int(truth.sum())}/{len(truth)}, called free 0; "
          f"2 cm free {int(free_by_margin.sum())}, called free {share:.3f}")
    assert share >= 0.98, f"only {share:.3f} of the configurations coal finds 2 cm free are called free"


def test_distance_never_exceeds_the_mesh_clearance(world):
    robot, model, scene, coal_world = world
    theta = _configs(robot, 40, seed=2)
    ours = model.distance(theta, scene).numpy()
    truth = coal_world.clearance(theta)
    free = truth > 0
    assert free.sum() >= 5
    assert (ours[free] <= truth[free] + 1e-9).all()
    assert (truth[free] - ours[free]).max() < 2 * model.budget + 0.01  # and not far below it
