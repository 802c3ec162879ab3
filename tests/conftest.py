"""Shared test configuration."""

import os

from hypothesis import settings

# CI runs the property tests with a fixed example sequence, so a submission's result does not depend on
# which random examples Hypothesis happens to draw; locally they explore new examples on every run.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
