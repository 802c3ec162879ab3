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
