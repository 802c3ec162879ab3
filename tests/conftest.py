"""Shared test configuration."""

import os

from hypothesis import settings

# CI runs the property tests with a fixed example sequence, so a submission's result does not depend on
# which random examples Hypothesis happens to draw; locally they explore new examples on every run.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


import pytest
import torch

# Device-following tests take the ``device`` fixture: they run on the CPU everywhere and on CUDA where it exists.
DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


@pytest.fixture(params=DEVICES)
def device(request) -> torch.device:
    return torch.device(request.param)


@pytest.fixture(scope="session")
def pose_ik_512():
    """``name -> (robot, PoseIK(robot, prototypes=512, samples=4000, seed=0).fit())`` for ``urdf/<name>.urdf``.

    Fitted once per session and shared by the pose-IK test modules, so the solver's sibling table (built on the
    first ``solve_all`` or ``near``, seconds on two cores) is built once too. Each call sets the backend back to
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
