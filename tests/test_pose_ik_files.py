"""Solver files as contracts: identity of the chain, corrupted files, atomic writes; unit-free solving; memory."""

import math
import os
from pathlib import Path

import pytest
import torch

from torchik import _numba
from torchik.data import make_dataset
from torchik.ik import PoseIK
from torchik.ik.files import _state_digest
from torchik.robots import load_robot

URDF = Path(__file__).resolve().parents[1] / "urdf"


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    robot = load_robot(URDF / "ur5.urdf")
    solver = PoseIK(robot, prototypes=64, samples=600, seed=0).fit()
    path = tmp_path_factory.mktemp("files") / "ur5.pt"
    solver.save(path)
    return robot, solver, path


def _state(path):
    return torch.load(path, weights_only=True)


def test_another_arm_with_the_same_joint_names_is_refused(saved, tmp_path):
    robot, _, path = saved
    # the same UR5 with a 0.3 m longer tool: same joint names, another chain
    text = (URDF / "ur5.urdf").read_text()
    longer = tmp_path / "ur5_long.urdf"
    marker = '<joint name="tool0_joint" type="fixed">'
    assert marker in text
    start = text.index(marker)
    origin = text.index("<origin", start)
    end = text.index("/>", origin)
    longer.write_text(text[:origin] + '<origin xyz="0 0.0 0.3823" rpy="0 0.0 0.0"' + text[end:])
    other = load_robot(longer)
    assert other.joint_names == robot.joint_names
    with pytest.raises(ValueError, match="another arm.*joint origins differ"):
        PoseIK.load(path, other)
    # PUMA 560: also joint1..joint6? any arm with six joints of other geometry is refused, whatever the names
    puma = load_robot("puma560")
    with pytest.raises(ValueError, match="another arm"):
        PoseIK.load(path, puma)


@pytest.mark.parametrize("damage", ["flip", "inf", "missing", "list", "extra_setting", "bad_setting", "format"])
def test_corrupted_files_are_refused(saved, tmp_path, damage):
    robot, _, path = saved
    state = _state(path)
    if damage == "flip":
        t = state["tensors"]["theta"].clone()
        t.view(torch.int64)[3, 2] ^= 1 << 40  # one bit of one stored prototype
        state["tensors"]["theta"] = t
        match = "digest"
    elif damage == "inf":
        state["tensors"]["theta"] = torch.full_like(state["tensors"]["theta"], math.inf)
        match = "digest|NaN or inf"
    elif damage == "missing":
        del state["tensors"]
        match = "'tensors' is missing"
    elif damage == "list":
        state["tensors"] = [1, 2, 3]
        match = "'tensors' is missing or not a dict"
    elif damage == "extra_setting":  # digested again: the settings are checked on their own too
        state["settings"]["warp_speed"] = 9
        state["state_digest"] = _state_digest(state)
        match = "invalid settings"
    elif damage == "bad_setting":
        state["settings"]["max_iter"] = -3
        state["state_digest"] = _state_digest(state)
        match = "invalid settings"
    else:
        state["format"] = "torchik.PoseIK/1"
        match = "format 'torchik.PoseIK/1'.*Fit the solver again"
    bad = tmp_path / f"{damage}.pt"
    torch.save(state, bad)
    with pytest.raises(ValueError, match=match):
        PoseIK.load(bad, robot)


@pytest.mark.parametrize("edit", ["origins", "base_link", "joint_names"])
def test_an_edited_chain_description_is_refused(saved, tmp_path, edit):
    """The chain part of the digest: an edit that the comparison with the robot cannot see (an origin moved by far
    less than its 1e-12 threshold, an end link removed) or that would name another arm is refused as corruption."""
    robot, _, path = saved
    state = _state(path)
    chain = state["chain"]
    if edit == "origins":
        chain["origins"] = chain["origins"] + 1e-14
    elif edit == "base_link":
        chain["base_link"] = None
    else:
        chain["joint_names"] = list(reversed(chain["joint_names"]))
    bad = tmp_path / f"{edit}.pt"
    torch.save(state, bad)
    with pytest.raises(ValueError, match="corrupted: its digest"):
        PoseIK.load(bad, robot)


def _format_2(state, sibling, sibling_ok):
    """``state`` (a /5 file) as ``torchik.PoseIK/2`` wrote it: the sibling table and its seed maps among the tensors,
    no state digest."""
    from torchik.ik.files import digest

    q, s, dof = sibling.shape
    state["format"] = "torchik.PoseIK/2"
    del state["state_digest"]
    state["tensors"].update(sibling=sibling, sibling_ok=sibling_ok,
                            sibling_map=torch.ones(q, s, dof, 6, dtype=torch.float64))
    state["tensor_digest"] = digest(state["tensors"])
    return state


def _format_4(state):
    """``state`` (a /5 file) as ``torchik.PoseIK/4`` wrote it: no sibling table."""
    from torchik.ik.files import digest

    state["format"] = "torchik.PoseIK/4"
    for name in ("sibling", "sibling_ok"):
        del state["tensors"][name]
    state["tensor_digest"] = digest(state["tensors"])
    return state


def test_a_format_2_file_loads_without_its_dead_field(saved, tmp_path):
    """A /2 file (sibling table and ``sibling_map`` saved) loads: the same answers as the solver it was saved from,
    its sibling table kept; saved again it is a /5 file with the sibling table and without ``sibling_map``."""
    robot, _, path = saved
    solver = PoseIK.load(path, robot)
    _, target = _poses(robot, 6, seed=70)
    every = solver.solve_all(target, max_solutions=8)
    sibling, sibling_ok = solver._siblings
    assert sibling.shape[1] > 0
    old = tmp_path / "v2.pt"
    torch.save(_format_2(_state(path), sibling, sibling_ok), old)
    loaded = PoseIK.load(old, robot)
    assert torch.equal(loaded._siblings[0], sibling) and torch.equal(loaded._siblings[1], sibling_ok)
    again = loaded.solve_all(target, max_solutions=8)
    assert torch.equal(again.converged, every.converged)
    assert torch.equal(again.theta.nan_to_num(), every.theta.nan_to_num())
    assert torch.equal(loaded.solve(target).theta, solver.solve(target).theta)
    loaded.save(tmp_path / "v3.pt")
    state = _state(tmp_path / "v3.pt")
    assert state["format"] == "torchik.PoseIK/5"
    assert "sibling_map" not in state["tensors"]
    assert torch.equal(state["tensors"]["sibling"], sibling) and torch.equal(state["tensors"]["sibling_ok"], sibling_ok)
    # a /2 file whose sibling table was never built loads too, and builds it on load, saying so
    empty = _format_2(_state(path), sibling[:, :0], sibling_ok[:, :0])
    torch.save(empty, tmp_path / "v2_empty.pt")
    with pytest.warns(UserWarning, match="without the sibling table.*building it now"):
        fresh = PoseIK.load(tmp_path / "v2_empty.pt", robot)
    assert torch.equal(fresh.solve_all(target, max_solutions=8).converged, every.converged)
    # a /2 file whose sibling table does not fit its prototypes is refused
    broken = _format_2(_state(path), sibling[1:], sibling_ok[1:])
    torch.save(broken, tmp_path / "v2_broken.pt")
    with pytest.raises(ValueError, match="sibling table"):
        PoseIK.load(tmp_path / "v2_broken.pt", robot)


def _poses(robot, n, seed):
    theta = make_dataset(robot, sampling="joint", n=n, seed=seed).theta
    return theta, robot.fk_pose(theta)


def test_queries_never_change_what_save_writes(saved, tmp_path):
    """``save`` writes the same bytes, and ``state_dict`` holds the same tensors, before and after every kind of
    query on every backend (the sibling table that ``solve_all`` and ``near`` build lives beside the state)."""
    robot, _, path = saved
    solver = PoseIK.load(path, robot)
    solver.save(tmp_path / "before.pt")
    state = {k: v.clone() for k, v in solver.state_dict().items()}
    theta, target = _poses(robot, 4, seed=71)
    for backend in ("compiled", "torch") if _numba.ENV_ENABLED else ("torch",):
        solver.backend = backend
        solver.solve(target)
        solver.solve(target[:, :3, 3])
        solver.solve_all(target, max_solutions=4)
        solver.solve(target, near=theta + 0.3)
        solver.solve(target, mask=[1, 1, 1, 1, 1, 0], near=theta)
        solver.solve_path(target, theta[0])
    solver(target.clone().requires_grad_(True)).sum().backward()
    solver.save(tmp_path / "after.pt")
    assert (tmp_path / "after.pt").read_bytes() == (tmp_path / "before.pt").read_bytes()
    after = solver.state_dict()
    assert after.keys() == state.keys() and all(torch.equal(after[k], state[k]) for k in state)


@pytest.mark.skipif(not _numba.ENV_ENABLED, reason="numba is not installed (the 'fast' extra)")
def test_the_compiled_record_survives_other_queries(saved):
    """One cache per job: ``near`` (which also converts the tables for the torch side) and torch-backend queries keep
    the compiled backend's record; a change of the settings replaces it."""
    robot, _, path = saved
    solver = PoseIK.load(path, robot, backend="compiled")
    theta, target = _poses(robot, 4, seed=72)
    solver.solve_all(target, max_solutions=4)  # builds the sibling table: the record of the full tables
    record = solver._caches.compiled[1]
    solver.solve(target, near=theta + 0.01)  # answers accepted from q: their domain check reads the torch tables
    solver.solve(target, near=theta + 0.3)
    solver.solve(target, mask=[1, 1, 1, 0, 0, 0])
    assert solver._caches.compiled[1] is record
    solver.backend = "torch"
    solver.solve(target)
    solver.solve_all(target, max_solutions=4)
    solver.backend = "compiled"
    solver.solve(target)
    assert solver._caches.compiled[1] is record
    solver.settings = solver.settings.replace(max_iter=20)
    solver.solve(target)
    assert solver._caches.compiled[1] is not record


def test_a_non_finite_table_is_refused_even_with_a_matching_digest(saved, tmp_path):
    from torchik.ik.files import digest as _digest

    robot, _, path = saved
    state = _state(path)
    state["tensors"]["pose"] = torch.full_like(state["tensors"]["pose"], math.inf)
    state["tensor_digest"] = _digest(state["tensors"])
    bad = tmp_path / "inf.pt"
    torch.save(state, bad)
    with pytest.raises(ValueError, match="NaN or inf"):
        PoseIK.load(bad, robot)


def test_truncated_and_foreign_files(saved, tmp_path):
    robot, _, path = saved
    data = path.read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="cannot read"):
        PoseIK.load(cut, robot)
    with pytest.raises(ValueError, match="cannot read"):
        PoseIK.load(tmp_path / "missing.pt", robot)


def test_save_checks_the_path_first_and_writes_atomically(saved, tmp_path, monkeypatch):
    _, solver, path = saved
    with pytest.raises(ValueError, match="is a directory"):
        solver.save(tmp_path)
    with pytest.raises(ValueError, match="does not exist"):
        solver.save(tmp_path / "nowhere" / "s.pt")
    target = tmp_path / "s.pt"
    solver.save(target)
    before = target.read_bytes()
    with pytest.raises(ValueError, match="exists"):
        solver.save(target)

    def dies(obj, f, *args, **kwargs):  # a write that stops half way (a full disk, a kill)
        f.write(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", dies)
    with pytest.raises(ValueError, match="No space left"):
        solver.save(target, overwrite=True)
    assert target.read_bytes() == before  # the old file is intact
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".s.pt")] == []  # no temporary left behind


def test_memory_is_checked_before_drawing_samples(monkeypatch):
    import torchik.ik.pose as pose

    robot = load_robot(URDF / "ur5.urdf")
    monkeypatch.setattr(os, "sysconf", lambda name: 1024 if name == "SC_AVPHYS_PAGES" else 4096)
    with pytest.raises(ValueError, match="GiB are available"):
        PoseIK(robot, prototypes=16, samples=10**6).fit()
    assert pose.BYTES_PER_SAMPLE > 0


def _scaled_ur5(tmp_path, factor):
    import re

    text = (URDF / "ur5.urdf").read_text()

    def scale(m):
        values = " ".join(f"{float(v) * factor!r}" for v in m.group(1).split())
        return f'xyz="{values}"'

    path = tmp_path / f"ur5_{factor:g}.urdf"
    path.write_text(re.sub(r'xyz="([^"]*)"', scale, text))
    return load_robot(path)


@pytest.mark.parametrize("factor", [1e-3, 1e3])
def test_success_does_not_depend_on_the_length_unit(tmp_path, factor):
    """The same arm in other units takes the same steps: the same answers, with a tolerance relative to the reach."""
    base = load_robot(URDF / "ur5.urdf")
    scaled = _scaled_ur5(tmp_path, factor)
    assert math.isclose(scaled.reach, base.reach * factor, rel_tol=1e-9)
    theta = make_dataset(base, sampling="joint", n=60, seed=60).theta
    answers = []
    for robot in (base, scaled):
        solver = PoseIK(robot, prototypes=256, samples=3000, seed=0, relative=True, backend="torch").fit()
        answers.append(solver.solve(robot.fk_pose(theta)))
    a, b = answers
    assert b.converged.float().mean() >= a.converged.float().mean() - 0.02
    assert a.converged.float().mean() >= 0.95
    same = (a.theta - b.theta).abs().amax(-1) <= 1e-4
    assert same.float().mean() >= 0.9


def test_a_format_4_file_gets_its_sibling_table_built_on_load(saved, tmp_path):
    """A /4 file (no sibling table, state digest) loads with a warning that names what is built; its table is the
    one that ``fit`` saved in the /5 file (the same construction from the same tables and settings), and saved again
    it is a /5 file."""
    robot, solver, path = saved
    old = tmp_path / "v4.pt"
    torch.save(_format_4(_state(path)), old)
    with pytest.warns(UserWarning, match="without the sibling table.*building it now"):
        loaded = PoseIK.load(old, robot)
    sibling, ok = solver._siblings
    assert torch.equal(loaded._siblings[1], ok)
    assert torch.allclose(loaded._siblings[0], sibling, rtol=0, atol=1e-8)
    loaded.save(tmp_path / "v5.pt")
    assert _state(tmp_path / "v5.pt")["format"] == "torchik.PoseIK/5"
    # the /4 state digest is still checked
    edited = _format_4(_state(path))
    edited["seed"] = 5
    torch.save(edited, tmp_path / "v4_edited.pt")
    with pytest.raises(ValueError, match="state digest"):
        PoseIK.load(tmp_path / "v4_edited.pt", robot)


@pytest.mark.parametrize("damage", ["flip", "shape", "slots", "missing"])
def test_a_damaged_sibling_table_is_refused(saved, tmp_path, damage):
    """The sibling table is under the file's digest: a flipped bit is corruption; a table of the wrong shape, or one
    with another slot count than the settings, is refused even with the digest recomputed."""
    from torchik.ik.files import digest as _digest

    robot, _, path = saved
    state = _state(path)
    t = state["tensors"]
    if damage == "flip":
        sib = t["sibling"].clone()
        sib.view(torch.int64)[0, 0, 0] ^= 1 << 30
        t["sibling"] = sib
        match = "digest"
    else:
        if damage == "shape":
            t["sibling"] = t["sibling"][1:]
            match = "sibling table has inconsistent shapes"
        elif damage == "slots":
            t["sibling"], t["sibling_ok"] = t["sibling"][:, :3], t["sibling_ok"][:, :3]
            match = "3 slots"
        else:
            del t["sibling_ok"]
            match = "sibling_ok.*missing"
        state["tensor_digest"] = _digest(t)
    torch.save(state, tmp_path / f"{damage}.pt")
    with pytest.raises(ValueError, match=match):
        PoseIK.load(tmp_path / f"{damage}.pt", robot)
