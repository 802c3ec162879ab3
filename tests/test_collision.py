"""torchik.collision on small URDFs written here: geometry reading, covers, queries, backends, errors, state."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchik import _numba
from torchik.collision import CollisionModel, Scene
from torchik.robots import load_robot

URDF = """<robot name="two">
  <link name="base"><collision><geometry><box size="0.2 0.2 0.1"/></geometry></collision></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.1"/>
    <axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <link name="l1"><collision><origin xyz="0 0 0.2"/><geometry><cylinder radius="0.04" length="0.3"/></geometry>
  </collision></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0 0 0.4" rpy="0.3 0 0.2"/>
    <axis xyz="0 1 0"/><limit lower="-2.5" upper="2.5" effort="1" velocity="1"/></joint>
  <link name="l2"><collision><origin xyz="0.15 0 0" rpy="0 1.5707963 0"/><geometry><capsule radius="0.03" length="0.2"/>
  </geometry></collision></link>
  <joint name="j3" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="0.3 0 0"/></joint>
  <link name="tip"><collision><geometry><sphere radius="0.03"/></geometry></collision>
    <collision><origin xyz="0.05 0 0"/><geometry><mesh filename="package://tools/m.stl" scale="0.5 0.5 0.5"/></geometry>
    </collision></link>
</robot>"""


@pytest.fixture(scope="module")
def two(tmp_path_factory):
    import trimesh

    root = tmp_path_factory.mktemp("two")
    (root / "pkgs" / "tools").mkdir(parents=True)
    trimesh.creation.icosphere(subdivisions=2, radius=0.04).export(root / "pkgs" / "tools" / "m.stl")
    (root / "two.urdf").write_text(URDF)
    robot = load_robot(root / "two.urdf", end_link="tip")
    model = CollisionModel.from_urdf(robot, root / "two.urdf", package_dirs=[root / "pkgs"], pair_samples=300)
    return root, robot, model


def _scene(dtype=torch.float64):
    pose = torch.eye(4, dtype=dtype)
    pose[:3, :3] = torch.tensor([[0.8, -0.6, 0.0], [0.0, 0.0, -1.0], [0.6, 0.8, 0.0]], dtype=dtype)
    pose[:3, 3] = torch.tensor([0.3, 0.1, 0.3])
    gen = torch.Generator().manual_seed(3)
    return (Scene(dtype=dtype).add_halfspace([0.0, 0.0, 1.0], -0.2).add_box([0.1, 0.2, 0.1], pose)
            .add_sphere([-0.3, 0.0, 0.4], 0.05).add_capsule([0.0, -0.3, 0.0], [0.0, -0.3, 0.6], 0.02)
            .add_points(torch.rand(200, 3, generator=gen, dtype=dtype) * 0.3 + 0.2, 0.01))


def _thetas(n, seed=0):
    gen = torch.Generator().manual_seed(seed)
    scale = torch.tensor([3.0, 2.5], dtype=torch.float64)
    return (torch.rand(n, 2, generator=gen, dtype=torch.float64) * 2 - 1) * scale


def test_frames_end_link_matches_fk(two):
    from torchik.collision import _torch

    _, robot, model = two
    theta = _thetas(50)
    rot, pos = _torch.frames(model._tensors(torch.float64, torch.device("cpu")), theta)
    pose = robot.fk_pose(theta)
    torch.testing.assert_close(rot[:, -1], pose[:, :3, :3], atol=1e-12, rtol=0)
    torch.testing.assert_close(pos[:, -1], pose[:, :3, 3], atol=1e-12, rtol=0)


def test_primitive_covers_contain_their_shapes(two):
    _, _, model = two
    s = model.spheres_
    def inside(link, pts):
        gap = np.linalg.norm(pts[:, None] - s[link][None, :, :3], axis=-1) - s[link][None, :, 3]
        return gap.min(1) <= 0
    corners = np.array([[x, y, z] for x in (-.1, .1) for y in (-.1, .1) for z in (-.05, .05)])
    assert inside("base", corners).all()
    ang = np.linspace(0, 2 * math.pi, 90)
    ring = np.stack([0.04 * np.cos(ang), 0.04 * np.sin(ang), np.full_like(ang, 0.05)], 1)
    assert inside("l1", ring).all() and inside("l1", ring + [0, 0, 0.3]).all()  # the cylinder's rims
    tip = np.array([[0.15 + 0.1 + 0.03, 0, 0], [0.15 - 0.13, 0, 0], [0.15, 0.03, 0]])
    assert inside("l2", tip).all()
    assert inside("tip", np.array([[0.0, 0.0, 0.03], [0.05 + 0.02, 0, 0]])).all()
    assert all(v <= model.budget for v in model.inflation_.values())


def test_generated_pairs_have_reasons(two):
    _, _, model = two
    assert model.disabled_[("base", "l1")] == "adjacent" and model.disabled_[("l2", "tip")] == "adjacent"
    assert set(model.disabled_.values()) <= {"adjacent", "default", "always", "never"}
    assert model.disabled_[("base", "tip")] == "never"  # the tip cannot fold down to the base (|j2| <= 2.5)
    with_all = CollisionModel.from_dict(model.robot, {**model.to_dict(), "disabled": []})
    hits = with_all._pair_collisions(_thetas(500, 9), [("base", "tip")])
    assert not hits.any()
    every = {tuple(sorted((a, b))) for i, a in enumerate(model.link_names_) for b in model.link_names_[i + 1:]}
    assert set(model.pairs_) | set(model.disabled_) == every and not set(model.pairs_) & set(model.disabled_)


def test_distance_reference_and_closest(two):
    """The sphere cover's clearance against the floor, written from the equations here."""
    _, _, model = two
    from torchik.collision import _torch

    theta = _thetas(40, 1)
    scene = Scene().add_halfspace([0.0, 0.0, 1.0], -0.06)
    arrays = model._tensors(torch.float64, torch.device("cpu"))
    c = _torch.world_spheres(arrays, theta)
    r = arrays.local[:, 3]
    floor = (c[..., 2] + 0.06 - r).amin(1)
    pairs = [(c[:, i] - c[:, j]).norm(dim=-1) - r[i] - r[j] for i, j in zip(arrays.pair_i, arrays.pair_j)]
    expect = torch.minimum(floor, torch.stack(pairs, 1).amin(1)) if pairs else floor
    model.backend = "torch"
    torch.testing.assert_close(model.distance(theta, scene), expect, atol=1e-12, rtol=0)
    close = model.closest(theta, scene)
    assert close.distance.shape == (40,) and len(close.names()) == 40
    assert all(a in model.link_names_ for a, _ in close.names())
    model.backend = "auto"


@pytest.mark.skipif(not _numba.ENV_ENABLED, reason="numba is not installed")
def test_backends_agree(two):
    _, _, model = two
    theta = _thetas(300, 2).reshape(3, 100, 2)
    scene = _scene()
    out = {}
    for backend in ("compiled", "torch"):
        model.backend = backend
        out[backend] = (model.distance(theta, scene), model.in_collision(theta, scene, margin=0.01),
                        model.closest(theta, scene))
    model.backend = "auto"
    torch.testing.assert_close(out["compiled"][0], out["torch"][0], atol=1e-12, rtol=0)
    assert torch.equal(out["compiled"][1], out["torch"][1])
    assert out["compiled"][1].any() and not out["compiled"][1].all()
    assert torch.equal(out["compiled"][2].other, out["torch"][2].other)
    assert out["compiled"][0].shape == (3, 100)


def test_gradient_finite_at_contact(two):
    """At contact with a ceiling (clearance 0) the gradient is finite and equals central finite differences."""
    _, robot, checked = two
    model = CollisionModel.from_dict(robot, {**checked.to_dict(), "pairs": [], "backend": "torch"})  # no self pairs
    theta = torch.tensor([[0.3, 1.2]], dtype=torch.float64)
    far = Scene().add_halfspace([0.0, 0.0, -1.0], -10.0)  # the solid z >= 10
    highest = 10.0 - float(model.distance(theta, far))  # the cover's highest point, on the moving links
    scene = Scene().add_halfspace([0.0, 0.0, -1.0], -highest)
    theta.requires_grad_(True)
    d = model.distance(theta, scene)
    (grad,) = torch.autograd.grad(d.sum(), theta)
    assert abs(float(d)) < 1e-12 and torch.isfinite(grad).all() and grad.abs().max() > 0
    h = 1e-6
    x = theta.detach()
    fd = torch.stack([(model.distance(x + h * e, scene) - model.distance(x - h * e, scene)) / (2 * h)
                      for e in torch.eye(2, dtype=torch.float64)], -1)
    torch.testing.assert_close(grad, fd, atol=1e-6, rtol=1e-4)


def test_float32_and_scene_checks(two):
    _, _, model = two
    theta = _thetas(5).float()
    assert model.distance(theta, _scene(torch.float32)).dtype == torch.float32
    with pytest.raises(ValueError, match="scene has dtype"):
        model.distance(theta, _scene())
    with pytest.raises(ValueError, match="margin"):
        model.in_collision(theta, margin=-0.1)
    with pytest.raises(ValueError, match="shape"):
        model.distance(torch.zeros(3, 5))
    with pytest.raises(ValueError, match="finite"):
        model.distance(torch.tensor([[0.0, float("nan")]]))
    with pytest.raises(TypeError, match="Scene"):
        model.distance(theta, scene="floor")
    with pytest.raises(ValueError, match="budget"):
        CollisionModel.from_urdf(model.robot, "x.urdf", budget=-0.01)


@pytest.mark.parametrize("call, match", [
    (lambda s: s.add_sphere([0, 0, float("nan")], 0.1), "finite"),
    (lambda s: s.add_sphere([0, 0, 0], -0.1), ">= 0"),
    (lambda s: s.add_box([0.1, -0.1, 0.1]), ">= 0"),
    (lambda s: s.add_points(np.array([[0, 0, np.inf]]), 0.1), "finite"),
    (lambda s: s.add_capsule([0, 0, 0], [0, 0, 1], -1), ">= 0"),
    (lambda s: s.add_halfspace([0, 0, 0], 0), "non-zero"),
])
def test_scene_refuses_bad_data(call, match):
    with pytest.raises(ValueError, match=match):
        call(Scene())


def test_missing_mesh_and_bad_srdf(two, tmp_path):
    root, robot, _ = two
    with pytest.raises(ValueError, match=r"m\.stl.*searched"):
        CollisionModel.from_urdf(robot, root / "two.urdf", package_dirs=[tmp_path])
    srdf = tmp_path / "bad.srdf"
    srdf.write_text('<robot name="two"><disable_collisions link1="base" link2="nope"/></robot>')
    with pytest.raises(ValueError, match="nope"):
        CollisionModel.from_urdf(robot, root / "two.urdf", package_dirs=[root / "pkgs"], srdf=srdf)
    broken = root / "pkgs" / "tools" / "broken.stl"
    broken.write_bytes(b"not a mesh")
    (tmp_path / "b.urdf").write_text(URDF.replace("m.stl", "broken.stl"))
    with pytest.raises(ValueError, match="broken.stl"):
        CollisionModel.from_urdf(robot, tmp_path / "b.urdf", package_dirs=[root / "pkgs"])


def test_dict_round_trip_and_attach(two):
    _, robot, model = two
    theta = _thetas(20, 4)
    again = CollisionModel.from_dict(robot, model.to_dict())
    assert again.pairs_ == model.pairs_ and again.disabled_ == model.disabled_
    torch.testing.assert_close(again.distance(theta, _scene()), model.distance(theta, _scene()))
    before = again.distance(theta, Scene().add_sphere([0.0, 0.0, 1.0], 0.05))
    again.attach("tip", [[0.0, 0.0, 0.0, 0.2]])
    after = again.distance(theta, Scene().add_sphere([0.0, 0.0, 1.0], 0.05))
    assert (after <= before).all() and (after < before).any()
    with pytest.raises(ValueError, match="nope"):
        again.attach("nope", [[0, 0, 0, 0.1]])
    with pytest.raises(ValueError, match=">= 0"):
        again.attach("tip", [[0, 0, 0, -0.1]])
