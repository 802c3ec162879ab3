"""torchik.geometry: each torch function against a reference written here from its equation, and each numba kernel
(torchik.geometry._kernels) equal to its torch twin on random inputs.

References: SciPy's rotation vectors and matrices (Rodrigues), the cross product for the skew matrix, the definition
of the pose error (``exp(e_rot) R = R*``), ``R*ᵀ v`` per half for the target frame, modulo arithmetic for the wrap.
"""

import math

import numpy as np
import pytest
import torch

from torchik import _numba, geometry

needs_numba = pytest.mark.skipif(not _numba.ENV_ENABLED, reason="numba is not installed (the 'fast' extra)")
TWO_PI = 2 * math.pi
F64 = torch.float64


def _gen(seed):
    return torch.Generator().manual_seed(seed)


def _rotvecs(n, seed, max_angle=math.pi - 1e-3):
    """Rotation vectors with uniformly drawn axes and angles in [0, max_angle]."""
    g = _gen(seed)
    axis = torch.randn(n, 3, generator=g, dtype=F64)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    return axis * (max_angle * torch.rand(n, 1, generator=g, dtype=F64))


def _poses(n, seed):
    """Rigid transforms ``[n, 4, 4]``: random rotations (SciPy-free: Rodrigues of random vectors) and positions."""
    pose = torch.zeros(n, 4, 4, dtype=F64)
    pose[:, :3, :3] = geometry.rotation_exp(_rotvecs(n, seed))
    pose[:, :3, 3] = torch.randn(n, 3, generator=_gen(seed + 1), dtype=F64)
    pose[:, 3, 3] = 1.0
    return pose


def _masks(n, seed):
    """0/1 masks ``[n, 6]`` with at least one 1 each, the full mask first."""
    m = (torch.rand(n, 6, generator=_gen(seed)) < 0.6).to(F64)
    m[0] = 1.0
    m[m.sum(-1) == 0, 0] = 1.0
    return m


def test_skew_is_the_cross_product():
    w, v = torch.randn(2, 50, 3, generator=_gen(0), dtype=F64)
    assert torch.allclose(geometry.skew(w) @ v[..., None], torch.cross(w, v, dim=-1)[..., None], rtol=0, atol=1e-14)
    assert torch.equal(geometry.skew(w).transpose(-1, -2), -geometry.skew(w))


def test_rotation_exp_matches_scipy_and_is_a_rotation():
    rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    w = torch.cat([_rotvecs(200, 1), torch.zeros(1, 3, dtype=F64), torch.tensor([[1e-9, -2e-9, 0.5e-9]], dtype=F64)])
    rot = geometry.rotation_exp(w)
    ref = torch.from_numpy(rotation.from_rotvec(w.numpy()).as_matrix())
    assert torch.allclose(rot, ref, rtol=0, atol=1e-14)
    eye = torch.eye(3, dtype=F64).expand_as(rot)
    assert torch.allclose(rot.transpose(-1, -2) @ rot, eye, rtol=0, atol=1e-14)
    assert torch.allclose(torch.linalg.det(rot), torch.ones(len(w), dtype=F64), rtol=0, atol=1e-14)
    # batched over several leading dimensions
    assert torch.equal(geometry.rotation_exp(w[:200].reshape(4, 50, 3)), rot[:200].reshape(4, 50, 3, 3))


def test_rotation_log_inverts_exp_and_matches_scipy():
    rotation = pytest.importorskip("scipy.spatial.transform").Rotation
    w = torch.cat([_rotvecs(300, 2), torch.zeros(1, 3, dtype=F64)])
    rot = torch.from_numpy(rotation.from_rotvec(w.numpy()).as_matrix())
    log = geometry.rotation_log(rot)
    assert torch.allclose(log, w, rtol=0, atol=1e-11)  # angles up to π − 1e-3: the axis is well conditioned
    assert torch.allclose(log, torch.from_numpy(rotation.from_matrix(rot.numpy()).as_rotvec()), rtol=0, atol=1e-11)
    assert torch.equal(geometry.rotation_log(rot.reshape(7, 43, 3, 3)), log.reshape(7, 43, 3))


def test_pose_error_is_the_motion_to_the_target():
    pose, goal = _poses(100, 3), _poses(100, 5)
    err = geometry.pose_error(pose[:, :3, :3], pose[:, :3, 3], goal)
    assert err.shape == (100, 6)
    assert torch.allclose(err[:, :3], goal[:, :3, 3] - pose[:, :3, 3], rtol=0, atol=0)
    # exp(e_rot) R = R*, the angle in [0, π]
    moved = geometry.rotation_exp(err[:, 3:]) @ pose[:, :3, :3]
    assert torch.allclose(moved, goal[:, :3, :3], rtol=0, atol=1e-9)
    assert (err[:, 3:].norm(dim=-1) <= math.pi).all()
    # a [3, 4] goal reads the same
    assert torch.equal(geometry.pose_error(pose[:, :3, :3], pose[:, :3, 3], goal[:, :3]), err)


def test_target_frame_rotates_by_the_targets_transpose_and_masks():
    goal, mask = _poses(64, 7), _masks(64, 8)
    vec = torch.randn(64, 6, 5, generator=_gen(9), dtype=F64)
    framed = geometry.to_target_frame(goal, mask, vec)
    rt = goal[:, :3, :3].transpose(-1, -2)
    ref = torch.cat([rt @ vec[:, :3], rt @ vec[:, 3:]], dim=1) * mask[..., None]
    assert torch.allclose(framed, ref, rtol=0, atol=1e-14)
    # [B, 6] (an error) as well as [B, 6, n] (Jacobian rows)
    assert torch.allclose(geometry.to_target_frame(goal, mask, vec[..., 0]), ref[..., 0], rtol=0, atol=1e-14)
    # the inverse on the masked rows: to(from(u)) = m u for u in the target frame, and a full mask inverts exactly
    u = torch.randn(64, 6, 5, generator=_gen(10), dtype=F64)
    back = geometry.from_target_frame(goal, mask, u)
    r = goal[:, :3, :3]
    assert torch.allclose(back, torch.cat([r @ (u * mask[..., None])[:, :3], r @ (u * mask[..., None])[:, 3:]], 1),
                          rtol=0, atol=1e-14)
    assert torch.allclose(geometry.to_target_frame(goal, mask, back), u * mask[..., None], rtol=0, atol=1e-14)
    full = torch.ones_like(mask)
    assert torch.allclose(geometry.from_target_frame(goal, full, geometry.to_target_frame(goal, full, vec)), vec,
                          rtol=0, atol=1e-14)


def _check_wrapped(out, theta, upper):
    upper = torch.as_tensor(upper, dtype=F64)
    assert ((out > upper - TWO_PI) & (out <= upper)).all()
    k = (theta - out) / TWO_PI  # a whole number of turns
    assert torch.allclose(k, k.round(), rtol=0, atol=1e-12)


def test_wrap_range_ends_and_the_rounding_edge():
    theta = torch.cat([20 * torch.randn(500, generator=_gen(11), dtype=F64),
                       torch.tensor([0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, TWO_PI, -TWO_PI], dtype=F64)])
    out = geometry.wrap(theta)
    _check_wrapped(out, theta, math.pi)
    # (−π, π]: both ends land on +π, the closed one
    assert geometry.wrap(torch.tensor([math.pi, -math.pi], dtype=F64)).tolist() == [math.pi, math.pi]
    # another window, broadcast per joint
    upper = torch.tensor([0.0, 1.0, 4.0], dtype=F64)
    grid = 20 * torch.randn(100, 3, generator=_gen(12), dtype=F64)
    _check_wrapped(geometry.wrap(grid, upper), grid, upper)
    # the rounding edge: just above the window, upper − θ = −1e-20 and the remainder rounds up to exactly 2π, which
    # would land on the open end upper − 2π
    edge = torch.tensor([1e-20, math.nextafter(math.pi, 4.0), -1e-20], dtype=F64)
    upper = torch.tensor([0.0, math.pi, -TWO_PI], dtype=F64)
    out = geometry.wrap(edge, upper)
    _check_wrapped(out, edge, upper)
    assert out[0].item() == 0.0 and out[2].item() == -TWO_PI  # the closed end, 1e-20 from the exact answer


def test_joint_difference_wraps_angular_joints_only():
    a, b = 10 * torch.randn(2, 200, 4, generator=_gen(13), dtype=F64)
    angular = torch.tensor([True, False, True, False])
    d = geometry.joint_difference(a, b, angular)
    assert torch.equal(d[:, 1], a[:, 1] - b[:, 1]) and torch.equal(d[:, 3], a[:, 3] - b[:, 3])
    _check_wrapped(d[:, [0, 2]], (a - b)[:, [0, 2]], math.pi)
    # opposite points: +π, not −π
    half = geometry.joint_difference(torch.tensor([math.pi], dtype=F64), torch.tensor([0.0], dtype=F64),
                                     torch.tensor([True]))
    assert half.item() == math.pi
    assert geometry.joint_difference(torch.tensor([0.0], dtype=F64), torch.tensor([math.pi], dtype=F64),
                                     torch.tensor([True])).item() == math.pi


def test_project_wraps_continuous_joints_then_clips():
    lower = torch.tensor([-1.0, -math.pi, 0.2, -3.0], dtype=F64)
    upper = torch.tensor([1.0, math.pi, 0.8, 2.0], dtype=F64)
    continuous = torch.tensor([False, True, False, True])
    theta = 10 * torch.randn(300, 4, generator=_gen(14), dtype=F64)
    out = geometry.project(theta, lower, upper, continuous)
    for j in (0, 2):  # clipped
        assert torch.equal(out[:, j], theta[:, j].clamp(lower[j].item(), upper[j].item()))
    _check_wrapped(out[:, 1], theta[:, 1], math.pi)  # (−π, π]: inside its limits, so only wrapped
    wrapped = upper[3] - torch.remainder(upper[3] - theta[:, 3], TWO_PI)  # (upper − 2π, upper], then clipped
    assert torch.allclose(out[:, 3], wrapped.clamp(lower[3].item(), upper[3].item()), rtol=0, atol=1e-12)
    assert torch.equal(geometry.project(theta, lower, upper), theta.clamp(lower, upper))


def test_pose_feature_is_position_and_two_scaled_columns():
    pose = _poses(20, 15).reshape(4, 5, 4, 4)
    feat = geometry.pose_feature(pose, 0.7)
    assert feat.shape == (4, 5, 9)
    assert torch.equal(feat[..., :3], pose[..., :3, 3])
    assert torch.allclose(feat[..., 3:6], 0.7 * pose[..., :3, 0], rtol=0, atol=0)
    assert torch.allclose(feat[..., 6:], 0.7 * pose[..., :3, 1], rtol=0, atol=0)


def _not_rigid(seed):
    """Six poses, each broken one way: skewed, scaled, reflected, a wrong last row, NaN, inf."""
    bad = _poses(6, seed)
    bad[0, 0, 1] += 1e-3
    bad[1, :3, :3] *= 1.001
    bad[2, :3, 2] *= -1.0  # det −1, still orthonormal
    bad[3, 3, 0] = 1e-3
    bad[4, 1, 3] = math.nan
    bad[5, 2, 2] = math.inf
    return bad


def test_rigid_check():
    good = _poses(50, 16)
    dev, right = geometry.rigid_deviation(good)
    assert (dev <= 1e-14).all() and right.all() and geometry.is_rigid(good).all()
    bad = _not_rigid(17)
    assert not geometry.is_rigid(bad).any()
    dev, right = geometry.rigid_deviation(bad[:4])
    rot = bad[:4, :3, :3]
    ortho = (rot.transpose(-1, -2) @ rot - torch.eye(3, dtype=F64)).abs().flatten(1).max(-1).values
    last = (bad[:4, 3] - torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=F64)).abs().max(-1).values
    assert torch.allclose(dev, torch.maximum(ortho, last), rtol=0, atol=1e-15)
    assert (dev[[0, 1, 3]] > 1e-4).all() and dev[2] < 1e-14
    assert right.tolist() == [True, True, False, True]
    # within the tolerance: a deviation of 1e-8 passes at the default tolerance, not at a tighter one
    close = good.clone()
    close[:, 0, 1] += 1e-8
    assert geometry.is_rigid(close).all() and not geometry.is_rigid(close, tol=1e-9).any()


# The numba kernels: each equal to its torch twin.


@pytest.fixture(scope="module")
def kernels():
    if not _numba.ENV_ENABLED:
        pytest.skip("numba is not installed (the 'fast' extra)")
    from torchik.geometry import _kernels

    return _kernels


@needs_numba
def test_kernel_wrap_and_close_equal_the_torch_forms(kernels):
    theta = torch.cat([20 * torch.randn(400, generator=_gen(20), dtype=F64),
                       torch.tensor([math.pi, -math.pi, 3 * math.pi, 0.0, 1e-20], dtype=F64)])
    upper = torch.cat([4 * torch.randn(400, generator=_gen(21), dtype=F64),
                       torch.tensor([math.pi, math.pi, math.pi, math.pi, 0.0], dtype=F64)])
    ref = geometry.wrap(theta, upper)
    out = torch.tensor([kernels.wrap(float(t), float(u)) for t, u in zip(theta, upper)], dtype=F64)
    _check_wrapped(out, theta, upper)
    assert torch.allclose(out, ref, rtol=0, atol=1e-13)  # a floor instead of torch's remainder: equal to rounding
    assert out[-5:].tolist() == ref[-5:].tolist()  # the ends and the rounding edge exactly
    a, b = 5 * torch.randn(2, 300, 5, generator=_gen(22), dtype=F64)
    angular = np.array([True, False, True, True, False])
    gap = geometry.joint_difference(a, b, torch.from_numpy(angular)).abs().amax(-1)
    for radius in (0.5, 3.0, 10.0):
        got = [kernels.close(x.numpy(), y.numpy(), angular, radius) for x, y in zip(a, b)]
        assert got == (gap <= radius).tolist()


@needs_numba
def test_kernel_project_equals_the_torch_form(kernels):
    lower = np.array([-1.0, -math.pi, 0.2, -3.0])
    upper = np.array([1.0, math.pi, 0.8, 2.0])
    continuous = np.array([False, True, False, True])
    theta = 10 * torch.randn(300, 4, generator=_gen(23), dtype=F64)
    ref = geometry.project(theta, torch.from_numpy(lower), torch.from_numpy(upper), torch.from_numpy(continuous))
    out = theta.numpy().copy()
    for row in out:
        kernels.project(row, lower, upper, continuous)
    assert torch.allclose(torch.from_numpy(out), ref, rtol=0, atol=1e-13)


@needs_numba
def test_kernel_pose_error_frames_and_feature_equal_the_torch_forms(kernels):
    pose, goal, mask = _poses(100, 24), _poses(100, 26), _masks(100, 27)
    ref = geometry.pose_error(pose[:, :3, :3], pose[:, :3, 3], goal)
    err = np.empty(6)
    for b in range(100):
        kernels.pose_error(goal[b].numpy(), pose[b, :3, :3].numpy(), pose[b, :3, 3].numpy(), err)
        assert np.allclose(err, ref[b].numpy(), rtol=0, atol=1e-12)
    vec = torch.randn(100, 6, 4, generator=_gen(28), dtype=F64)
    to_ref = geometry.to_target_frame(goal, mask, vec)
    from_ref = geometry.from_target_frame(goal, mask, vec)
    tmp = np.empty(3)
    for b in range(100):
        v = vec[b].numpy().copy()
        kernels.to_target_frame(goal[b].numpy(), mask[b].numpy(), v, tmp)
        assert np.allclose(v, to_ref[b].numpy(), rtol=0, atol=1e-14)
        v = vec[b].numpy().copy()
        kernels.from_target_frame(goal[b].numpy(), mask[b].numpy(), v, tmp)
        assert np.allclose(v, from_ref[b].numpy(), rtol=0, atol=1e-14)
    feat = np.empty(9)
    ref = geometry.pose_feature(goal, 0.9)
    for b in range(100):
        kernels.pose_feature(goal[b].numpy(), 0.9, feat)
        assert np.array_equal(feat, ref[b].numpy())


@needs_numba
def test_kernel_rigid_check_equals_the_torch_form(kernels):
    good = _poses(30, 29)
    assert kernels.all_rigid(good.numpy(), geometry.RIGID_TOL)
    for pose in _not_rigid(30):
        assert not geometry.is_rigid(pose)
        assert not kernels.all_rigid(torch.cat([good, pose[None]]).numpy(), geometry.RIGID_TOL)
    close = good.clone()
    close[:, 0, 1] += 1e-8
    assert kernels.all_rigid(close.numpy(), 1e-6) and not kernels.all_rigid(close.numpy(), 1e-9)
