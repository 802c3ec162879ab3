"""Calibration under hostile input: corrupted and edited calibration files, data in the wrong unit or from another arm,
updates that would spoil a calibration, malformed measurement files, empty and foreign tensors, Ctrl-C.

Every expectation is written here from what the data is: the "real" arm is a perturbed URDF (tests/test_calibration.py),
the errors are measured with its forward kinematics, file contents are compared field by field with what was saved.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from test_calibration import real_arm, uniform
from torchik.calibration import calibrate, load_calibration, read_measurements, update, write_measurements
from torchik.calibration import files
from torchik.robots import load_robot

F64 = torch.float64
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    nominal = load_robot("puma560")
    real = real_arm(nominal, tmp_path_factory.mktemp("hostile"), 5)
    theta = uniform(nominal, 120, 0)
    cal = calibrate(nominal, theta, real.fk_pose(theta), residual=None)
    return nominal, real, theta, cal


def random_rigid(n: int, seed: int) -> torch.Tensor:
    """Rigid poses unrelated to any arm: uniform rotations, positions uniform in a 0.5 m box (within reach)."""
    out = torch.eye(4, dtype=F64).repeat(n, 1, 1)
    out[:, :3, :3] = torch.from_numpy(Rotation.random(n, random_state=seed).as_matrix())
    out[:, :3, 3] = torch.from_numpy(np.random.default_rng(seed).uniform(-0.5, 0.5, (n, 3)))
    return out


def median_error(robot, theta, poses) -> float:
    with torch.no_grad():
        return float((robot.fk_pose(theta)[:, :3, 3] - poses[:, :3, 3]).norm(dim=-1).median())


def same(a, b) -> bool:
    """Structural equality of two file dictionaries: same keys, same types, tensors equal in dtype, shape and bits."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        if not (isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape):
            return False
        return a.numel() == 0 or bool((a.contiguous().view(torch.uint8) == b.contiguous().view(torch.uint8)).all())
    return type(a) is type(b) and (a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)))


# ---------------------------------------------------------------------------------------------------- files
@pytest.mark.filterwarnings("ignore:Detected pickle protocol")  # what torch.load says of a flipped protocol byte
def test_single_byte_flips_never_load_a_changed_calibration(case, tmp_path):
    """Flip one byte at 97 offsets spread over the file and at each of its first 200 bytes (the archive's header and
    the pickle's start): each load raises ValueError or gives exactly the saved state (the saved dictionary, re-saved
    from what loaded, bit for bit)."""
    _, _, _, cal = case
    path = tmp_path / "c.pt"
    cal.save(path)
    original = torch.load(path, weights_only=True)
    data = path.read_bytes()
    offsets = sorted({*np.linspace(0, len(data) - 1, 97).astype(int).tolist(), *range(0, min(200, len(data)))})
    caught = identical = 0
    for offset in offsets:
        flipped = bytearray(data)
        flipped[offset] ^= 0xFF
        target = tmp_path / "flip.pt"
        target.write_bytes(bytes(flipped))
        try:
            loaded = load_calibration(target)
        except ValueError:
            caught += 1
            continue
        again = tmp_path / "again.pt"
        loaded.save(again, overwrite=True)
        assert same(torch.load(again, weights_only=True), original), f"byte {offset} loaded a changed calibration"
        identical += 1
    assert caught + identical == len(offsets) and caught > 0.5 * len(offsets)


def _rewrite(path: Path, edit, *, redigest: bool = False) -> None:
    state = torch.load(path, weights_only=True)
    edit(state)
    if redigest:
        state["digest"] = files.digest(state)
    torch.save(state, path)


@pytest.mark.parametrize("redigest", [False, True], ids=["digest-kept", "digest-recomputed"])
@pytest.mark.parametrize("field", ["urdf", "nominal_urdf"])
def test_another_arms_urdf_is_refused(case, tmp_path, field, redigest):
    """The URDF text replaced by the HP6's: the digest refuses it; an editor who also recomputes the digest is refused
    by the checks of the text against the recorded nominal chain and the identified parameters."""
    _, _, _, cal = case
    path = tmp_path / "c.pt"
    cal.save(path)
    other = load_robot("hp6").urdf_path.read_text()
    _rewrite(path, lambda s: s.__setitem__(field, other), redigest=redigest)
    with pytest.raises(ValueError, match="digest" if not redigest else "URDF|chain|joints"):
        load_calibration(path)


def test_a_nominal_chain_record_that_is_not_the_nominal_urdf_is_refused(case, tmp_path):
    """Joint limits do not move the chain's poses: only the recorded nominal chain can tell the edit."""
    _, _, _, cal = case
    path = tmp_path / "c.pt"
    cal.save(path)

    def edit(state):
        state["nominal_chain"]["limits"][0, 1] += 0.1

    _rewrite(path, edit, redigest=True)
    expected = r"nominal URDF is not the chain it records \(joint limits differ by up to 0\.1"
    with pytest.raises(ValueError, match=expected):
        load_calibration(path)


def test_edited_stored_data_with_a_recomputed_digest_is_refused(case, tmp_path):
    _, _, _, cal = case
    path = tmp_path / "c.pt"
    cal.save(path)

    def edit(state):
        state["state"]["poses"][0, 0, 3] += 0.01

    _rewrite(path, edit, redigest=True)
    with pytest.raises(ValueError, match="does not reproduce the errors"):
        load_calibration(path)


@pytest.mark.parametrize("field", [*files.FIELDS, "state.theta", "state.p", "residual_none_ok", "nominal_chain.axes"])
def test_every_missing_field_is_one_value_error(case, tmp_path, field):
    _, _, _, cal = case
    path = tmp_path / "c.pt"
    cal.save(path)
    if field == "residual_none_ok":  # the geometric calibration stores residual=None: that is a value, not a hole
        assert torch.load(path, weights_only=True)["residual"] is None
        load_calibration(path)
        return
    outer, _, inner = field.partition(".")
    _rewrite(path, lambda s: (s[outer] if inner else s).pop(inner or outer))
    with pytest.raises(ValueError, match=rf"fields .*{field.replace('.', '[.]')} \(missing\)"):
        load_calibration(path)


def test_a_valid_header_without_fields_and_malformed_fields(tmp_path):
    path = tmp_path / "c.pt"
    torch.save({"format": files.FORMAT, "version": files.VERSION}, path)
    with pytest.raises(ValueError, match=r"name \(missing\), label \(missing\)"):
        load_calibration(path)
    torch.save({"format": files.FORMAT, "version": "2"}, path)
    with pytest.raises(ValueError, match="format version is '2'"):
        load_calibration(path)
    torch.save({"format": files.FORMAT, "version": 1}, path)
    with pytest.raises(ValueError, match="format version 1, which holds no integrity check"):
        load_calibration(path)


def test_malformed_field_is_named(case, tmp_path):
    _, _, _, cal = case
    path = tmp_path / "c.pt"
    cal.save(path)
    _rewrite(path, lambda s: s.__setitem__("task_dim", "6"))
    with pytest.raises(ValueError, match=r"task_dim \(a str\)"):
        load_calibration(path)


def test_a_clean_file_loads_as_saved(case, tmp_path):
    nominal, real, _, cal = case
    cal.save(tmp_path / "c.pt")
    loaded = load_calibration(tmp_path / "c.pt")
    test = uniform(nominal, 30, 9)
    assert torch.equal(loaded.fk_pose(test), cal.fk_pose(test)) and loaded.parameters == cal.parameters


# ---------------------------------------------------------------------------------------------------- units
@pytest.mark.parametrize("kind", ["positions", "poses"])
def test_millimetres_are_refused_by_name(case, kind):
    nominal, real, theta, _ = case
    poses = real.fk_pose(theta)
    if kind == "positions":
        data = poses[:, :3, 3] * 1000
    else:
        data = poses.clone()
        data[:, :3, 3] *= 1000
    with pytest.raises(ValueError, match="look like millimetres"):
        calibrate(nominal, theta, data, residual=None)


def test_centimetres_are_named_and_a_wrong_arm_is_not_called_a_unit(case):
    nominal, real, theta, _ = case
    positions = real.fk_pose(theta)[:, :3, 3]
    with pytest.raises(ValueError, match="look like centimetres"):
        calibrate(nominal, theta, positions * 100, residual=None)
    far = positions + torch.tensor([5.0, 0.0, 0.0], dtype=F64)  # 5 m away: no unit explains it
    with pytest.raises(ValueError, match="must be metres in the robot's base frame"):
        calibrate(nominal, theta, far, residual=None)


# ---------------------------------------------------------------------------------------------------- plausibility
def test_poses_from_nowhere_are_refused_or_kept_loudly(case):
    nominal, _, theta, _ = case
    poses = random_rigid(theta.shape[0], 1)
    with pytest.raises(ValueError, match="do not come from the arm 'puma560'.*force=True"):
        calibrate(nominal, theta, poses, residual=None, max_iter=5)
    with pytest.warns(RuntimeWarning, match="median residual"):
        kept = calibrate(nominal, theta, poses, residual=None, max_iter=5, force=True)
    assert median_error(kept, theta, poses) > 1e-3  # the reference: the kept robot's error, measured here
    assert kept.report.warning is not None and "WARNING" in kept.report.summary()


def test_an_exact_fit_is_plausible(case):
    nominal, real, theta, cal = case
    assert cal.report.warning is None and median_error(cal, theta, real.fk_pose(theta)) < 1e-9


def test_update_with_foreign_poses_is_refused_and_changes_nothing(case):
    nominal, real, theta, cal = case
    new = uniform(nominal, 60, 7)
    foreign = real.fk_pose(uniform(nominal, 60, 8))  # real poses, but of other readings
    before = median_error(cal, theta, real.fk_pose(theta))
    with pytest.raises(ValueError, match="worsen the median error on the 120 stored samples"):
        cal.update(new, foreign, max_iter=3)
    assert median_error(cal, theta, real.fk_pose(theta)) == before
    with pytest.warns(RuntimeWarning, match="worsen"):
        kept = update(cal, new, foreign, max_iter=3, force=True)
    assert median_error(kept, theta, real.fk_pose(theta)) > 1e-3 and "worsen" in kept.report.warning


def test_update_with_the_same_arm_is_accepted(case):
    nominal, real, _, cal = case
    new = uniform(nominal, 40, 11)
    more = cal.update(new, real.fk_pose(new), max_iter=3)
    assert more.report.warning is None and median_error(more, new, real.fk_pose(new)) < 1e-9


# ---------------------------------------------------------------------------------------------------- edges
def test_empty_update_and_foreign_devices(case):
    nominal, real, theta, cal = case
    with pytest.raises(ValueError, match=r"update: theta and poses hold no samples \(0 rows\)"):
        cal.update(theta[:0], real.fk_pose(theta)[:0])
    with pytest.raises(ValueError, match="calibrate: theta and poses hold no samples"):
        calibrate(nominal, theta[:0], real.fk_pose(theta)[:0])
    with pytest.raises(ValueError, match="'meta' device"):
        calibrate(nominal, theta.to("meta"), real.fk_pose(theta))
    with pytest.raises(ValueError, match="poses is on the 'meta' device"):
        cal.update(theta, real.fk_pose(theta).to("meta"))


# ---------------------------------------------------------------------------------------------------- measurement files
def _csv(path: Path, header: str, rows: list[str], bom: bool = False) -> Path:
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + ("\n".join([header, *rows]) + "\n").encode())
    return path


@pytest.fixture(scope="module")
def header(case):
    return ",".join([*case[0].joint_names, "x", "y", "z"])


def test_csv_bom_is_read(case, header, tmp_path):
    nominal = case[0]
    row = ",".join(["0.1"] * 6 + ["0.2", "0.3", "0.4"])
    theta, pos = read_measurements(_csv(tmp_path / "m.csv", header, [row, row], bom=True), nominal)
    assert torch.equal(theta, torch.full((2, 6), 0.1, dtype=F64))
    assert torch.equal(pos, torch.tensor([[0.2, 0.3, 0.4]] * 2, dtype=F64))


def test_csv_repeated_column_is_refused(case, header, tmp_path):
    row = ",".join(["0.1"] * 6 + ["0.2", "0.3", "0.4", "0.5"])
    with pytest.raises(ValueError, match=r"names columns \['x'\] more than once"):
        read_measurements(_csv(tmp_path / "m.csv", header + ",x", [row]), case[0])


def test_csv_bad_values_are_named_by_row_and_column(case, header, tmp_path):
    good = ",".join(["0.1"] * 6 + ["0.2", "0.3", "0.4"])
    short = ",".join(["0.1"] * 6 + ["0.2", "0.3"])
    word = ",".join(["0.1"] * 4 + ["abc", "0.1", "0.2", "0.3", "0.4"])
    rows = [good] * 70000 + [""] + [short]  # past the first block, after a blank line: data row 70001, line 70003
    with pytest.raises(ValueError, match=r"row 70001 \(line 70003\) has 8 values; the header has 9"):
        read_measurements(_csv(tmp_path / "m.csv", header, rows), case[0])
    expected = rf"row 3 \(line 4\), column '{case[0].joint_names[4]}': 'abc' is not a number"
    with pytest.raises(ValueError, match=expected):
        read_measurements(_csv(tmp_path / "m.csv", header, [good, good, word]), case[0])


def test_csv_of_many_rows_matches_the_python_reference(case, tmp_path):
    """Block boundaries: 140,001 rows with quaternions read as the csv module and the quaternion formula read them."""
    nominal, real, _, _ = case
    theta = uniform(nominal, 140_001, 3)
    poses = real.fk_pose(theta)
    path = tmp_path / "big.csv"
    write_measurements(path, nominal, theta, poses)
    th, ps = read_measurements(path, nominal)
    assert th.shape == (140_001, 6) and torch.equal(th, theta)
    assert float((ps - poses).abs().max()) < 1e-12


def test_npz_object_array_is_explained(case, tmp_path):
    nominal = case[0]
    path = tmp_path / "m.npz"
    theta = np.empty((3, 6), dtype=object)
    theta[:] = 0.1
    np.savez(path, theta=theta, positions=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="'theta' .* holds Python objects .*allow_pickle=False"):
        read_measurements(path, nominal)
    np.savez(path, theta=np.full((3, 6), "a"), positions=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="'theta' .* has dtype <U1; expected numbers"):
        read_measurements(path, nominal)


def test_write_measurements_keeps_an_existing_file(case, tmp_path):
    nominal, real, theta, _ = case
    path = tmp_path / "m.csv"
    path.write_text("mine")
    with pytest.raises(ValueError, match="exists; pass overwrite=True"):
        write_measurements(path, nominal, theta, real.fk_pose(theta))
    assert path.read_text() == "mine"
    write_measurements(path, nominal, theta, real.fk_pose(theta), overwrite=True)
    assert torch.equal(read_measurements(path, nominal)[0], theta)


# ---------------------------------------------------------------------------------------------------- command line
def test_cli_refuses_millimetres_and_implausible_data_unless_forced(case, tmp_path, capsys):
    from torchik.cli import main

    nominal, real, theta, _ = case
    poses = real.fk_pose(theta)
    mm = poses.clone()
    mm[:, :3, 3] *= 1000
    write_measurements(tmp_path / "mm.csv", nominal, theta, mm)
    argv = ["calibrate", "--robot", "puma560", "--residual", "none", "--holdout", "0"]
    assert main([*argv, "--data", str(tmp_path / "mm.csv"), "--out", str(tmp_path / "a.pt")]) == 2
    assert "millimetres" in capsys.readouterr().err and not (tmp_path / "a.pt").exists()
    write_measurements(tmp_path / "nowhere.csv", nominal, theta[:40], random_rigid(40, 2))
    assert main([*argv, "--data", str(tmp_path / "nowhere.csv"), "--out", str(tmp_path / "b.pt")]) == 2
    assert "do not come from the arm" in capsys.readouterr().err and not (tmp_path / "b.pt").exists()
    with pytest.warns(RuntimeWarning):
        code = main([*argv, "--data", str(tmp_path / "nowhere.csv"), "--out", str(tmp_path / "b.pt"), "--force"])
    assert code == 0 and "WARNING, kept with force=True" in capsys.readouterr().out
    assert load_calibration(tmp_path / "b.pt").report.warning is not None


def test_cli_ctrl_c_is_one_line_exit_130_and_no_output(case, tmp_path):
    """SIGINT while ``torchik calibrate`` runs (reading and fitting 40,000 samples with the residual search takes far
    longer than the 8 s waited): one line, exit status 130, no output file and no temporary file."""
    nominal, real, _, _ = case
    theta = uniform(nominal, 40000, 4)
    write_measurements(tmp_path / "m.csv", nominal, theta, real.fk_pose(theta))
    out = tmp_path / "c.pt"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "torchik.cli", "calibrate", "--robot", "puma560", "--data",
                             str(tmp_path / "m.csv"), "--out", str(out), "--urdf", str(tmp_path / "c.urdf"), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(8)
    assert proc.poll() is None, "the calibration ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130 and stderr.strip().splitlines() == ["torchik: interrupted"], stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.csv"]


def test_progress_of_the_fit_is_shown_when_asked(case, capsys):
    """Plain lines on a non-terminal (torchik._progress): the LM iterations and the residual candidates, then the
    elapsed time; nothing without ``progress=True``."""
    nominal, real, theta, _ = case
    calibrate(nominal, theta, real.fk_pose(theta), max_iter=4, progress=True)
    err = capsys.readouterr().err.splitlines()
    assert err[0] == "calibrate: geometric identification: 0/4 iterations"
    assert "calibrate: residual model search: 0/5 candidates" in err
    assert sum(line.endswith(" s") and "done in" in line for line in err) >= 2
    calibrate(nominal, theta, real.fk_pose(theta), max_iter=4, residual=None)
    assert capsys.readouterr().err == ""
