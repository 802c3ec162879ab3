"""``torchik.viz`` without a browser: the arm's shapes read from URDFs, the chain frames, what the page receives
(meshes, frames, colours, obstacles, paths, errors), scene files, ``plot_arm`` and ``torchik view``'s errors.

References are written here from the equations: the chain frames from the chain export's step rule
(:meth:`Robot.serial_chain_arrays`: origin, then Rodrigues' rotation or the translation along the axis), boxes from
their URDF sizes and origins, quaternions back to matrices by their formula.
"""

from __future__ import annotations

import importlib.util
import json
import re
import math
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import torch

from torchik.collision import Scene
from torchik.robots import load_robot
from torchik.viz import geometry, plot_arm, read_arm
from torchik.viz import scene as nodes

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "collision"
PANDA = DATA / "example-robot-data/robots/panda_description/urdf/panda.urdf"


def _rodrigues(axis, angle):
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


def _reference_frames(robot, theta):
    """Frame 0 the identity; frame s + 1 = frame s · origin[s] · motion of step s's joint (if any)."""
    origins, joint, axis, prismatic = robot.serial_chain_arrays()
    t = np.eye(4)
    out = [t]
    for s, o in enumerate(origins):
        t = t @ o
        j = int(joint[s])
        if j >= 0:
            m = np.eye(4)
            if prismatic[j]:
                m[:3, 3] = axis[j] / np.linalg.norm(axis[j]) * float(theta[j])
            else:
                m[:3, :3] = _rodrigues(axis[j], float(theta[j]))
            t = t @ m
        out.append(t)
    return np.stack(out)


def _quat_matrix(q):
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _segment_distance(p, a, b):
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


@pytest.fixture(scope="module")
def ur5():
    return load_robot("ur5")


@pytest.fixture(scope="module")
def panda():
    robot = load_robot(PANDA, end_link="panda_hand_tcp")
    with pytest.warns(UserWarning, match="could not be read"):
        arm = read_arm(robot, package_dirs=[DATA])
    return robot, arm


# ----------------------------------------------------------------------------- frames
@pytest.mark.parametrize("name", ["ur5", "puma560", "planar2r"])
def test_chain_frames_follow_the_step_rule(name):
    robot = load_robot(name)
    lower, upper = robot.joint_limits.unbind(-1)
    theta = lower + (upper - lower) * torch.rand(5, robot.dof, generator=torch.Generator().manual_seed(1),
                                                 dtype=torch.float64)
    frames = geometry.chain_frames(robot, theta)
    assert frames.shape == (5, len(robot.step_names) + 1, 4, 4)
    for b in range(5):
        np.testing.assert_allclose(frames[b], _reference_frames(robot, theta[b].numpy()), atol=1e-12)
    np.testing.assert_allclose(frames[:, -1], robot.fk_pose(theta).numpy(), atol=1e-12)
    np.testing.assert_allclose(geometry.chain_frames(robot, theta[2]), frames[2], atol=0)  # batched = single


def test_chain_frames_refuse_bad_theta(ur5):
    with pytest.raises(ValueError, match=r"theta must have shape \[\.\.\., 6\]"):
        geometry.chain_frames(ur5, torch.zeros(5, dtype=torch.float64))
    with pytest.raises(ValueError, match="finite"):
        geometry.chain_frames(ur5, torch.full((6,), float("nan"), dtype=torch.float64))


# ----------------------------------------------------------------------------- shapes
def test_an_arm_without_geometry_is_drawn_as_capsules_along_the_chain(ur5):
    arm = read_arm(ur5, capsule_radius=0.02)
    origins = ur5.serial_chain_arrays()[0]
    steps = [s for s, o in enumerate(origins) if np.linalg.norm(o[:3, 3]) > 1e-6]
    assert [p.frame for p in arm.parts] == steps and arm.missing == ()
    assert {p.kind for p in arm.parts} == {"capsule"}
    for part in arm.parts:
        end = origins[part.frame][:3, 3]
        d = _segment_distance(part.vertices, np.zeros(3), end)
        # Every vertex lies on the capsule's surface, radius 0.02 about the segment from frame s to the next joint.
        np.testing.assert_allclose(d, 0.02, atol=2e-3)
        tips = [np.linalg.norm(part.vertices - e, axis=1).min() for e in (np.zeros(3), end)]
        assert max(tips) < 0.021  # reaches both ends


def test_missing_visual_meshes_fall_back_to_collision_and_are_named(panda):
    robot, arm = panda
    assert len(arm.missing) == 11 and all("meshes/visual/" in m and "not found" in m for m in arm.missing)
    assert "link0.dae (panda_link0)" in arm.missing[0]
    assert set(arm.links.values()) == {"collision"}
    # The left finger rides on the hand's frame (its prismatic joint held at 0, z 0.0584 m above the hand); its first
    # collision box is 22 x 15 x 20 mm at (0, 18.5, 11) mm in the finger's frame.
    hand_frame = robot.step_names.index("panda_hand_joint") + 1
    finger = [p for p in arm.parts if p.link == "panda_leftfinger"]
    assert len(finger) == 4 and {p.frame for p in finger} == {hand_frame}
    box = finger[0].vertices
    centre, half = np.array([0.0, 0.0185, 0.011 + 0.0584]), np.array([0.011, 0.0075, 0.01])
    np.testing.assert_allclose(box.min(0), centre - half, atol=1e-12)
    np.testing.assert_allclose(box.max(0), centre + half, atol=1e-12)
    theta = torch.tensor([0.3, -0.4, 0.0, -2.0, 0.0, 1.8, 0.8], dtype=torch.float64)
    frames = _reference_frames(robot, theta.numpy())
    world = dict((id(p), v) for p, v in geometry.world_parts(arm, geometry.chain_frames(robot, theta)))
    np.testing.assert_allclose(world[id(finger[0])], box @ frames[hand_frame][:3, :3].T + frames[hand_frame][:3, 3],
                               atol=1e-12)


def test_visual_primitives_materials_and_missing_files(tmp_path):
    urdf = tmp_path / "arm.urdf"
    urdf.write_text("""<robot name="two">
      <material name="red"><color rgba="1 0 0 1"/></material>
      <link name="base"><visual><geometry><box size="0.2 0.2 0.1"/></geometry><material name="red"/></visual></link>
      <link name="upper">
        <visual><geometry><mesh filename="nowhere/upper.stl"/></geometry></visual>
        <collision><origin xyz="0 0 0.25"/><geometry><cylinder radius="0.05" length="0.5"/></geometry></collision>
      </link>
      <link name="tip"/>
      <joint name="j1" type="revolute"><parent link="base"/><child link="upper"/><origin xyz="0 0 0.1"/>
        <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
      <joint name="j2" type="revolute"><parent link="upper"/><child link="tip"/><origin xyz="0 0 0.5"/>
        <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
    </robot>""")
    robot = load_robot(urdf)
    with pytest.warns(UserWarning, match=r"nowhere/upper\.stl \(upper\): not found"):
        arm = read_arm(robot)
    assert arm.missing == ("nowhere/upper.stl (upper): not found",)
    # The tip has no geometry and no segment: each step's segment belongs to a link that has geometry of its own.
    assert arm.links == {"base": "visual", "upper": "collision"}
    base = [p for p in arm.parts if p.link == "base"][0]
    assert base.colour == (255, 0, 0) and base.frame == 0
    np.testing.assert_allclose(base.vertices.max(0), [0.1, 0.1, 0.05], atol=1e-12)
    upper = [p for p in arm.parts if p.link == "upper"][0]
    assert upper.kind == "collision" and upper.colour == geometry.COLOURS["collision"] and upper.frame == 1
    radial = np.linalg.norm(upper.vertices[:, :2], axis=1)
    assert radial.max() == pytest.approx(0.05, abs=1e-9)
    np.testing.assert_allclose([upper.vertices[:, 2].min(), upper.vertices[:, 2].max()], [0.0, 0.5], atol=1e-12)
    # No capsule where a link has geometry: the base (frame 0) and the upper arm (frame 1) have theirs.
    assert not [p for p in arm.parts if p.kind == "capsule" and p.link in ("base", "upper")]


def test_read_arm_errors(ur5, tmp_path):
    with pytest.raises(TypeError, match="robot must be a torchik.robots.Robot"):
        read_arm("ur5")
    with pytest.raises(ValueError, match="cannot read URDF"):
        read_arm(ur5, tmp_path / "none.urdf")
    other = tmp_path / "other.urdf"
    other.write_text('<robot name="x"><link name="a"/></robot>')
    with pytest.raises(ValueError, match=r"lacks the robot's joints \['joint1'"):
        read_arm(ur5, other)


# ----------------------------------------------------------------------------- what the page receives
def test_arm_nodes_place_frames_and_hang_parts_below_them(panda):
    robot, arm = panda
    theta = torch.tensor([0.1, 0.2, -0.3, -1.5, 0.4, 1.2, -0.6], dtype=torch.float64)
    frames = geometry.chain_frames(robot, theta)
    built = nodes.arm_nodes(arm, frames, "/arm")
    frame_nodes = [n for n in built if n.kind == "frame"]
    assert [n.name for n in frame_nodes] == [f"/arm/f{k}" for k in range(len(frames))]
    reference = _reference_frames(robot, theta.numpy())
    for n, f in zip(frame_nodes, reference):
        np.testing.assert_allclose(n.position, f[:3, 3], atol=1e-12)
        np.testing.assert_allclose(_quat_matrix(n.wxyz), f[:3, :3], atol=1e-9)
        assert n.wxyz[0] >= 0
    meshes = [n for n in built if n.kind == "mesh"]
    assert len(meshes) == len(arm.parts)
    assert meshes[0].name == "/arm/f0/panda_link0_0"
    finger = [n for n in meshes if "/panda_leftfinger_" in n.name]
    assert [n.name.rsplit("/", 1)[1] for n in finger] == [f"panda_leftfinger_{i}" for i in range(4)]
    assert all(n.colour == geometry.COLOURS["collision"] and n.opacity == 1.0 for n in meshes)
    ghost = nodes.arm_nodes(arm, frames, "/ghost2", colour=nodes.HIT, opacity=0.3)
    assert all(n.name.startswith("/ghost2/f") for n in ghost)
    assert {(n.colour, n.opacity) for n in ghost if n.kind == "mesh"} == {(nodes.HIT, 0.3)}
    moved = nodes.frame_updates("/arm", frames)
    assert [m[0] for m in moved] == [n.name for n in frame_nodes]


def test_scene_nodes_are_the_obstacles():
    pose = torch.eye(4, dtype=torch.float64)
    pose[:3, :3] = torch.as_tensor(_rodrigues([0, 0, 1], 0.5))
    pose[:3, 3] = torch.tensor([0.5, 0.2, 0.2])
    scene = (Scene().add_halfspace([0, 0, 1], -0.03).add_box([0.3, 0.2, 0.4], pose).add_sphere([0, 0.5, 0.6], 0.05)
             .add_capsule([0.3, -0.4, 0.0], [0.3, -0.4, 0.8], 0.04).add_points(torch.zeros(7, 3), 0.01))
    floor, box, ball, capsule, cloud = nodes.scene_nodes(scene, extent=1.5)
    assert [n.name for n in (floor, box, ball, capsule, cloud)] == [
        "/scene/halfspace0", "/scene/box1", "/scene/sphere2", "/scene/capsule3", "/scene/points4"]
    np.testing.assert_allclose(floor.position, [0, 0, -0.03], atol=1e-15)
    np.testing.assert_allclose(floor.size, [3.0, 3.0, 0.002])
    np.testing.assert_allclose(_quat_matrix(floor.wxyz)[:, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(box.size, [0.3, 0.2, 0.4])
    np.testing.assert_allclose(box.position, [0.5, 0.2, 0.2])
    np.testing.assert_allclose(_quat_matrix(box.wxyz), pose[:3, :3].numpy(), atol=1e-12)
    assert ball.kind == "sphere" and ball.radius == 0.05 and box.colour == nodes.HIT
    world = capsule.vertices @ _quat_matrix(capsule.wxyz).T + capsule.position
    d = _segment_distance(world, np.array([0.3, -0.4, 0.0]), np.array([0.3, -0.4, 0.8]))
    np.testing.assert_allclose(d, 0.04, atol=2e-3)
    assert world[:, 2].max() == pytest.approx(0.84, abs=1e-3)
    assert cloud.kind == "points" and cloud.points.shape == (7, 3) and cloud.radius == 0.01


def test_cover_nodes_ride_on_the_chain_frames(ur5):
    from torchik.collision import CollisionModel

    model = CollisionModel.__new__(CollisionModel)  # a hand-made model: one link, two spheres
    rel = np.eye(4)
    rel[:3, 3] = [0.0, 0.0, 0.1]
    model.link_names_ = ("link3",)
    model.anchors_ = {"link3": (3, rel)}
    model.spheres_ = {"link3": np.array([[0.1, 0.0, 0.0, 0.05], [0.0, 0.2, 0.0, 0.03]])}
    theta = torch.tensor([0.3, -0.5, 0.7, 0.1, 0.2, 0.3], dtype=torch.float64)
    frames = geometry.chain_frames(ur5, theta)
    built = nodes.cover_nodes(model, frames)
    assert [n.name for n in built if n.kind == "frame"] == [f"/cover/f{k}" for k in range(len(frames))]
    assert not any(n.visible for n in built if n.kind == "frame")  # hidden until the toggle
    spheres = [n for n in built if n.kind == "sphere"]
    assert [n.name for n in spheres] == ["/cover/f3/link3_0", "/cover/f3/link3_1"]
    f3 = _reference_frames(ur5, theta.numpy())[3]
    for n, (x, y, z, r) in zip(spheres, model.spheres_["link3"]):
        world = f3 @ rel @ np.array([x, y, z, 1.0])
        np.testing.assert_allclose(frames[3][:3, :3] @ n.position + frames[3][:3, 3], world[:3], atol=1e-12)
        assert n.radius == r


def test_path_and_error_colours():
    tool = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], dtype=np.float64)
    line, dots = nodes.path_nodes(tool, np.array([False, False, True, False]), np.array([False, False, False, True]))
    assert line.kind == "segments" and line.points.shape == (3, 2, 3)
    np.testing.assert_array_equal(line.points[1], tool[1:3])
    first, into_jump, into_hit = (tuple(int(v) for v in c[0]) for c in line.colours)
    assert (into_jump, into_hit) == (nodes.JUMP, nodes.HIT) and first not in (nodes.JUMP, nodes.HIT)
    np.testing.assert_array_equal(dots.points, tool[2:3])
    assert len(nodes.path_nodes(tool, np.zeros(4, bool))) == 1  # no jump, no dots
    (errors,) = nodes.error_nodes(tool, np.array([0.0, 0.001, 0.002, 0.004]), scale=0.002)
    expected = [nodes.FREE, tuple(round((a + b) / 2) for a, b in zip(nodes.FREE, nodes.HIT)), nodes.HIT, nodes.HIT]
    assert [tuple(int(v) for v in c) for c in errors.colours] == expected


# ----------------------------------------------------------------------------- scene files
def _scene():
    pose = torch.eye(4, dtype=torch.float64)
    pose[:3, :3] = torch.as_tensor(_rodrigues([1, 1, 0], 0.7))
    pose[:3, 3] = torch.tensor([0.5, -0.2, 0.3])
    return (Scene().add_halfspace([0, 0, 2], -0.06).add_box([0.3, 0.2, 0.1], pose).add_sphere([0, 0.5, 0.6], 0.05)
            .add_capsule([0.3, -0.4, 0.0], [0.3, -0.4, 0.8], 0.04).add_points([[0, 0, 1], [0, 1, 0]], 0.01))


def test_scene_file_round_trip(tmp_path):
    scene = _scene()
    path = scene.save(tmp_path / "cell.json")
    text = json.loads(path.read_text())
    assert text["format"] == "torchik.Scene/1"
    assert [e["kind"] for e in text["entries"]] == ["halfspace", "box", "sphere", "capsule", "points"]
    assert text["entries"][0] == {"kind": "halfspace", "normal": [0.0, 0.0, 1.0], "offset": -0.03}
    back = Scene.load(path)
    assert back.names == scene.names
    for field in ("spheres", "sphere_owner", "capsules", "box_rot", "box_pos", "box_half", "halfspaces"):
        assert torch.allclose(getattr(back, field), getattr(scene, field), atol=1e-15), field
    with pytest.raises(ValueError, match="exists"):
        scene.save(path)
    scene.save(path, overwrite=True)


@pytest.mark.parametrize("content, message", [
    ("{", "not a JSON scene file"),
    ('{"format": "other"}', "expected a scene of format 'torchik.Scene/1', got 'other'"),
    ('{"format": "torchik.Scene/1", "entries": {}}', "'entries' must be a list"),
    ('{"format": "torchik.Scene/1", "entries": [{"kind": "cone"}]}', "entry 0 must be a dict with 'kind' one of"),
    ('{"format": "torchik.Scene/1", "entries": [{"kind": "sphere", "center": [0, 0, 0]}]}',
     r"entry 0 \(sphere\) must have the fields \['center', 'radius'\]"),
    ('{"format": "torchik.Scene/1", "entries": [{"kind": "box", "size": [1, 1, 1]}, '
     '{"kind": "sphere", "center": [0, 0], "radius": 1}]}', r"entry 1 \(sphere\): .*center must have shape \[3\]"),
    ('{"format": "torchik.Scene/1", "entries": [{"kind": "sphere", "center": [0, 0, 0], "radius": -1}]}',
     "radius must be >= 0"),
])
def test_scene_file_errors(tmp_path, content, message):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=message):
        Scene.load(path)


def test_scene_file_missing(tmp_path):
    with pytest.raises(ValueError, match="cannot read it"):
        Scene.load(tmp_path / "none.json")


# ----------------------------------------------------------------------------- plot_arm
def test_plot_arm_draws_parts_frames_and_scene(ur5):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    theta = torch.tensor([0.3, -1.0, 1.2, -0.5, 0.4, 0.0], dtype=torch.float64)
    scene = Scene().add_halfspace([0, 0, 1], -0.02).add_box([0.2, 0.2, 0.2])
    fig = plot_arm(ur5, theta, scene=scene)
    ax = fig.axes[0]
    polys = [c for c in ax.collections if isinstance(c, Poly3DCollection)]
    capsules = sum(1 for o in ur5.serial_chain_arrays()[0] if np.linalg.norm(o[:3, 3]) > 1e-6)
    assert len(polys) == capsules + 1 + 1  # the capsules, the box, the floor
    steps = len(ur5.step_names)
    assert len(ax.lines) == 1 + 3 * (steps + 1)  # the chain, then x, y and z of every frame
    chain = np.array(ax.lines[0].get_data_3d()).T
    np.testing.assert_allclose(chain, _reference_frames(ur5, theta.numpy())[:, :3, 3], atol=1e-12)
    tool = chain[-1]
    for lim, v in zip((ax.get_xlim(), ax.get_ylim(), ax.get_zlim()), tool):
        assert lim[0] < v < lim[1]
    fig2 = plot_arm(ur5, theta, frames=False, title="x")
    assert len(fig2.axes[0].lines) == 0 and fig2.axes[0].get_title() == "x"
    ax2 = plot_arm(ur5, theta * 0, ax=ax, colour="0.6", alpha=0.3).axes[0]
    assert ax2 is ax
    stretched = _reference_frames(ur5, np.zeros(6))[:, :3, 3]
    for points in (chain, stretched):  # the axes hold both arms
        for lim, v in zip((ax.get_xlim(), ax.get_ylim(), ax.get_zlim()), points.T):
            assert lim[0] <= v.min() and v.max() <= lim[1]


def test_plot_arm_errors(ur5):
    with pytest.raises(ValueError, match=r"theta must have shape \[6\]"):
        plot_arm(ur5, torch.zeros(7, dtype=torch.float64))
    with pytest.raises(TypeError, match="cover must be a bool or a CollisionModel"):
        plot_arm(ur5, torch.zeros(6, dtype=torch.float64), cover="yes")
    with pytest.raises(TypeError, match="robot must be"):
        plot_arm("ur5", torch.zeros(6))


# ----------------------------------------------------------------------------- the viewer and its command
needs_viser = pytest.mark.skipif(importlib.util.find_spec("viser") is None,
                                 reason="the viewer needs viser (the 'viz' extra)")


def test_viewer_checks_its_arguments(ur5):
    from torchik.viz import Viewer

    with pytest.raises(TypeError, match="robot must be"):
        Viewer("ur5")
    with pytest.raises(TypeError, match="solver must be a torchik.ik.PoseIK"):
        Viewer(ur5, solver=object())
    with pytest.raises(TypeError, match="scene must be"):
        Viewer(ur5, scene=[])
    with pytest.raises(ValueError, match=r"port must be an int in \[0, 65535\]"):
        Viewer(ur5, port=70000)
    with pytest.raises(ValueError, match=r"path must have shape \[N, 4, 4\]"):
        Viewer(ur5, path=torch.zeros(3, 4))
    assert Viewer(ur5).host == "127.0.0.1"


def _elbow_ball(robot, radius):
    """A hand-made collision model: one sphere of ``radius`` about the elbow joint (frame 3), no self-collision."""
    from torchik.collision import CollisionModel

    state = {"budget": 0.01, "backend": "torch", "links": ["link3"], "spheres": {"link3": [[0.0, 0.0, 0.0, radius]]},
             "inflation": {"link3": 0.0}, "anchors": {"link3": (3, np.eye(4))}, "parents": {"link3": None},
             "pairs": [], "disabled": []}
    return CollisionModel(robot, state)


@needs_viser
def test_viewer_solves_the_target_shows_branches_and_plays_a_path(ur5):
    from torchik.ik import PoseIK
    from torchik.viz import Viewer

    solver = PoseIK(ur5, prototypes=256, seed=0).fit()
    goal_theta = torch.tensor([0.4, -1.2, 1.4, -0.8, -1.2, 0.3], dtype=torch.float64)
    goal = ur5.fk_pose(goal_theta)
    elbows = [_reference_frames(ur5, q)[3][2, 3] for q in solver.solve_all(goal).theta.numpy() if np.isfinite(q).all()]
    floor = float(np.median(elbows))  # some branches' elbows above it, some below
    scene = Scene().add_halfspace([0.0, 0.0, 1.0], floor)
    start = torch.tensor([0.3, -1.1, 1.3, -0.7, -1.1, 0.2], dtype=torch.float64)
    with Viewer(ur5, solver, scene, collision=_elbow_ball(ur5, 0.05), theta=start, port=0) as viewer:
        assert viewer.url_.startswith("http://127.0.0.1:") and viewer.server.get_host() == "127.0.0.1"
        viewer.move_target(goal.numpy())
        assert torch.allclose(ur5.fk_pose(torch.as_tensor(viewer.theta_)), goal, atol=1e-6)
        assert np.abs(viewer.theta_ - goal_theta.numpy()).max() < 1e-4  # near the start: the same branch
        assert [s.value for s in viewer.sliders] == pytest.approx(viewer.theta_.tolist(), abs=1e-9)
        assert "converged **True**" in viewer.status.content
        viewer.show_branches()
        branches = viewer.branches_
        assert len(branches) == 8
        for q in branches:
            assert torch.allclose(ur5.fk_pose(torch.as_tensor(q)), goal, atol=1e-6)
        # The clearance of the elbow ball against the floor {z <= floor}: z3 - floor - r.
        expected = [_reference_frames(ur5, q)[3][2, 3] - floor - 0.05 for q in branches]
        np.testing.assert_allclose(viewer.branch_clearance_, expected, atol=1e-9)
        assert (viewer.branch_clearance_ > 0).any() and (viewer.branch_clearance_ <= 0).any()
        assert viewer.branch_text.content.startswith("8 branch(es)")
        viewer.jump_to_branch(5)
        np.testing.assert_array_equal(viewer.theta_, branches[5])
        with pytest.raises(ValueError, match=r"index must lie in \[0, 8\), got 8"):
            viewer.jump_to_branch(8)
        viewer.sliders[0].value = 0.25  # as a drag of the slider does
        assert viewer.theta_[0] == 0.25
        viewer.clear_path()
        line = goal.repeat(6, 1, 1)
        line[:, 2, 3] += torch.linspace(0.0, 0.05, 6, dtype=torch.float64)
        for pose in line:
            viewer.move_target(pose.numpy())
            viewer.record_target()
        assert viewer.path_text.content == "6 target(s) recorded"
        path = viewer.solve_path()
        assert torch.allclose(ur5.fk_pose(path.theta), line, atol=1e-6)
        assert viewer.path_text.content.startswith("6 target(s) recorded; solved: ")


@needs_viser
def test_viewer_takes_a_path_of_targets(ur5):
    from torchik.ik import PoseIK
    from torchik.viz import Viewer

    solver = PoseIK(ur5, prototypes=256, seed=0).fit()
    theta = torch.tensor([0.4, -1.2, 1.4, -0.8, -1.2, 0.3], dtype=torch.float64)
    line = ur5.fk_pose(theta).repeat(5, 1, 1)
    line[:, 0, 3] += torch.linspace(0.0, 0.04, 5, dtype=torch.float64)
    with Viewer(ur5, solver, path=line, theta=theta, port=0) as viewer:
        assert viewer.path_text.content == "5 target(s) recorded"
        path = viewer.solve_path()
        assert torch.allclose(ur5.fk_pose(path.theta), line, atol=1e-6)
        assert not bool(path.jump.any())
        assert viewer.path_text.content == "5 target(s) recorded; solved: 0 jump(s)"
        viewer.clear_path()
        assert viewer.solve_path() is None and viewer.path_text.content == "0 target(s) recorded"


@needs_viser
def test_viewer_of_a_calibration_shows_both_arms_and_the_errors(ur5, tmp_path, capsys):
    from torchik.calibration import calibrate
    from torchik.viz import Viewer

    theta = torch.rand(100, 6, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 4 - 2
    shift = torch.eye(4, dtype=torch.float64)
    shift[2, 3] = 0.002
    cal = calibrate(ur5, theta, shift @ ur5.fk_pose(theta), holdout=0.2, residual=None)
    with Viewer(cal, port=0) as viewer:
        assert torch.allclose(viewer.nominal_.fk_pose(theta[:3]), ur5.fk_pose(theta[:3]), atol=1e-12)
        text = viewer.calibration_text.content
        nominal = np.asarray(cal.report.errors["train/nominal"][0])
        # The shoulder 2 mm high: every nominal error is 2 mm.
        assert f"| train nominal | {1e3 * np.median(nominal):.3f} |" in text and "2.000" in text
        assert "| holdout calibrated |" in text
    from torchik.cli import main

    cal.save(tmp_path / "cal.pt")
    sock, port = _busy_port()  # should the check let it through, the busy port ends the command: no hang
    try:
        assert main(["view", "puma560", "--calibration", str(tmp_path / "cal.pt"), "--port", str(port)]) == 2
    finally:
        sock.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "calibrates 'ur5'" in err[0] and "not ROBOT's 'puma560'" in err[0]


def _busy_port():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s, s.getsockname()[1]


@needs_viser
def test_view_busy_port_is_one_error_line(capsys):
    from torchik.cli import main

    sock, port = _busy_port()
    try:
        assert main(["view", "ur5", "--port", str(port)]) == 2
    finally:
        sock.close()
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("torchik: error: ") and f"127.0.0.1:{port}" in err[0]


@needs_viser
@pytest.mark.parametrize("argv, message", [
    (["view", "ur5", "--port", "99999"], r"--port: must lie in \[0, 65535\]"),
    (["view", "nosuch"], "neither a shipped robot"),
    (["view", "ur5", "--scene", "none.json"], "Scene.load: 'none.json': cannot read it"),
    (["view", "ur5", "--path", "none.npy"], "--path 'none.npy' cannot be read"),
])
def test_view_errors_are_one_line(capsys, argv, message):
    from torchik.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert re.search(message, err[0]), err[0]


@needs_viser
def test_view_prints_the_address_and_ends_on_ctrl_c_with_one_line(tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "torchik.cli", "view", "ur5", "--port", "0"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    try:
        line = proc.stdout.readline()
        assert line.startswith("torchik view: ur5 at http://127.0.0.1:") and "(Ctrl-C to stop)" in line
        port = int(line.split("127.0.0.1:")[1].split()[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=30) as page:  # it serves the page
            assert page.status == 200 and b"<html" in page.read().lower()
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    assert err.strip().splitlines() == ["torchik: interrupted"] and out == ""


def test_view_help_imports_neither_torch_nor_viser():
    probe = ("import contextlib, io, sys\nfrom torchik.cli import main\nout = io.StringIO()\n"
             "with contextlib.redirect_stdout(out):\n    code = main(['view', '--help'])\n"
             "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'torch', 'viser', 'matplotlib', 'lightning'})\n"
             "print(code, heavy, '--calibration' in out.getvalue() and '127.0.0.1' in out.getvalue())")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert done.stdout.split("\n")[-2] == "0 [] True"


def test_import_torchik_viz_does_not_import_viser():
    done = subprocess.run([sys.executable, "-c", "import sys, torchik.viz; print('viser' in sys.modules)"],
                          capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "False"
