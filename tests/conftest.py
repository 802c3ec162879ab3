"""Shared test configuration."""

import os

if os.environ.get("PYTEST_XDIST_WORKER"):
    # under pytest-xdist every worker gets one core: torch's and OpenBLAS's thread pools would otherwise spin
    # against the other workers (subprocesses started by tests inherit the setting)
    for _name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ.setdefault(_name, "1")

from hypothesis import settings

# CI runs the property tests with a fixed example sequence, so a submission's result does not depend on
# which random examples Hypothesis happens to draw; locally they explore new examples on every run.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


import pytest
import torch

# pytest-xdist (``--dist loadgroup`` in pyproject.toml) sends each group of tests to one worker. Every module is its
# own group, so its module-scoped fixtures run once; the modules that start Ray share one group, and so do the
# modules that share the session's fitted pose solvers (``pose_ik_512``).
_GROUPS = {
    "test_study_ray.py": "ray", "test_study_interrupt.py": "ray",
    "test_ik_backends.py": "pose_ik", "test_ik_motion.py": "pose_ik", "test_pose_ik.py": "pose_ik",
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            name = item.path.name
            item.add_marker(pytest.mark.xdist_group(_GROUPS.get(name, name)))

# Device-following tests take the ``device`` fixture: they run on the CPU everywhere and on CUDA where it exists.
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(scope="session")
def pose_ik_512():
    """``name -> (robot, PoseIK(robot, prototypes=512, samples=4000, seed=0).fit())`` for ``urdf/<name>.urdf``.

    Fitted once per session and shared by the pose-IK test modules, so the solver's sibling table (built by ``fit``,
    seconds on two cores) is built once too. Each call sets the backend back to
    ``"auto"``; a test that changes anything else on the solver puts it back.
    """
    from pathlib import Path

    from torchik.ik import PoseIK
    from torchik.robots import load_robot

    urdf = Path(__file__).resolve().parents[1] / "urdf"
    fitted = {}

    def get(name: str):
        if name not in fitted:
            robot = load_robot(urdf / f"{name}.urdf")
            fitted[name] = (robot, PoseIK(robot, prototypes=512, samples=4000, seed=0).fit())
        fitted[name][1].backend = "auto"
        return fitted[name]

    return get
