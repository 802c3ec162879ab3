"""Every script in examples/ runs, as a user would run it, at small sizes.

Each runs in a subprocess with this interpreter (the project's venv) and must exit 0 without a
rank-deficiency warning. Examples written for the pose-IK API (``PoseIK``, ``HybridIK``,
``solve(T, near=q)``) are skipped until that API is in ``torchik.ik``.
"""

from __future__ import annotations

import importlib.util

import inspect
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import torchik.ik

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

needs_pose_ik = pytest.mark.skipif(not hasattr(torchik.ik, "PoseIK"), reason="needs torchik.ik.PoseIK")
needs_hybrid_ik = pytest.mark.skipif(not hasattr(torchik.ik, "HybridIK"), reason="needs torchik.ik.HybridIK")
needs_near = pytest.mark.skipif(
    not (hasattr(torchik.ik, "PoseIK") and "near" in inspect.signature(torchik.ik.PoseIK.solve).parameters),
    reason="needs torchik.ik.PoseIK.solve(T, near=q)")


def readme_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(encoding="utf-8"), re.S)


def run_example(name: str, *args: str, timeout: float = 300) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run([sys.executable, str(EXAMPLES / name), *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=timeout)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"examples/{name} failed:\n{log}"
    assert "rank deficient" not in log, f"examples/{name} warns:\n{log}"
    return proc.stdout


def test_every_example_has_a_test():
    tested = {"model_in_torch_module.py", "sweep.py", "study_on_ray.py", "pose_ik_urdf.py", "ik_path.py",
              "hybrid_ik.py", "calibration.py", "collision_ik.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_collision_ik_example():
    out = run_example("collision_ik.py", "--targets", "40", "--prototypes", "512")
    found = re.search(r"solve\(T, scene=scene\):\s+(\d+)/40 reach the target collision-free", out)
    assert found and int(found.group(1)) >= 39, out


def test_calibration_example():
    out = run_example("calibration.py", "--samples", "800")
    median = {name: float(m) for name, m in re.findall(r"IK with the (\w+) ?\w*\s*: real-arm position error median ([\d.]+)", out)}
    assert median["calibrated"] < 0.1 < median["nominal"], out


def test_model_in_torch_module():
    out = run_example("model_in_torch_module.py", "--steps", "150")
    assert "learned" in out and "dθ/dx" in out


def test_sweep():
    out = run_example("sweep.py", "--runs", "2")
    assert out.count("<- selected") == 1 and "test MS" in out


@pytest.fixture(scope="module")
def local_study(tmp_path_factory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("study-local")
    return out, run_example("study_on_ray.py", "--out", str(out), "--models", "RBFN")


@pytest.mark.xdist_group("ray")  # with the other Ray tests; the local run is its reference
def test_study_local(local_study):
    out, printed = local_study
    assert printed.startswith("RBFN") and (out / "planar2r" / "report.md").is_file()


@pytest.mark.xdist_group("ray")  # with the other Ray tests; the local run is its reference
def test_study_on_ray_gives_the_local_numbers(local_study, tmp_path):
    if importlib.util.find_spec("ray") is None:  # never import ray here: it reads the loopback switch once
        pytest.skip("needs the ray extra")
    ray = run_example("study_on_ray.py", "--out", str(tmp_path), "--models", "RBFN", "--backend", "ray")
    assert local_study[1].splitlines()[:-1] == ray.splitlines()[:-1]   # same selection and test MS; paths differ


@needs_pose_ik
def test_pose_ik_urdf(tmp_path):
    out = run_example("pose_ik_urdf.py", "--targets", "20", "--prototypes", "256", "--backend", "torch",
                      "--save", str(tmp_path / "ur5_ik.pt"))
    assert "same answers" in out and (tmp_path / "ur5_ik.pt").is_file()


@needs_pose_ik
def test_pose_ik_urdf_other_arm():
    out = run_example("pose_ik_urdf.py", "--urdf", "urdf/iiwa14.urdf", "--targets", "10", "--prototypes", "256",
                      "--backend", "torch")
    assert "iiwa" in out.lower()


@needs_near
def test_ik_path():
    out = run_example("ik_path.py", "--waypoints", "20", "--prototypes", "256", "--backend", "torch")
    assert "20/20 waypoints converged" in out


@needs_hybrid_ik
def test_hybrid_ik():
    out = run_example("hybrid_ik.py")
    assert "213/213 converged" in out and "in_domain=False" in out


#: The README's blocks run at small sizes, like the examples: a 256-prototype seed model (the default 2048 makes
#: ``fit`` build a larger sibling table) and a study without figures and TensorBoard (the study's
#: tests check those). Every other line runs as written.
README_SMALL = {
    "PoseIK(robot, seed=0)": "PoseIK(robot, prototypes=256, seed=0)",
    "PoseIK(robot, collision=model, seed=0)": "PoseIK(robot, collision=model, prototypes=256, seed=0)",
    'quick=True))': 'quick=True, figures=False, tensorboard=False))',
}


def test_readme_small_sizes_apply():
    blocks = readme_blocks()
    for text in README_SMALL:
        assert sum(text in code for code in blocks) == 1, text


@pytest.mark.parametrize("index", range(len(readme_blocks())))
def test_readme_python_block_runs(index, tmp_path):
    code = readme_blocks()[index]
    for text, small in README_SMALL.items():
        code = code.replace(text, small)
    if "PoseIK" in code and not hasattr(torchik.ik, "PoseIK"):
        pytest.skip("needs torchik.ik.PoseIK")
    (tmp_path / "urdf").symlink_to(ROOT / "urdf")           # the README's paths are relative to the repository
    (tmp_path / "tests").symlink_to(ROOT / "tests")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"README.md's python block {index} failed:\n{code}\n{log}"
    assert "Warning" not in log, f"README.md's python block {index} warns:\n{log}"


def test_models_guide_runs_as_one_session(tmp_path):
    text = (ROOT / "docs" / "guides" / "models.md").read_text(encoding="utf-8")
    code = "\n".join(re.findall(r"```python\n(.*?)```", text, re.S))
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=300)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"docs/guides/models.md's python blocks failed:\n{log}"
    assert "Warning" not in log, f"docs/guides/models.md's python blocks warn:\n{log}"
