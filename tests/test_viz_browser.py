"""The viewer in a real browser: headless Chromium (Debian's ``chromium``) loads the page of a :class:`Viewer` on a free
loopback port; the 3-D canvas must draw, and a target moved through viser's Python API must move the joints the page
shows. Skipped, with the reason, where Playwright or Chromium is missing (``.ci/run`` installs Chromium)."""

from __future__ import annotations

import math

import pytest
import torch

from viz_browser import browser_missing, canvas_png, drawn_fraction, open_page, settle, wait_for_text

pytest.importorskip("viser", reason="the viewer needs viser (the 'viz' extra)")
_MISSING = browser_missing()
pytestmark = pytest.mark.skipif(_MISSING is not None, reason=f"no browser test: {_MISSING}")


@pytest.fixture(scope="module")
def viewer():
    from torchik.robots import load_robot
    from torchik.viz import Viewer

    v = Viewer(load_robot("ur5"), port=0, theta=torch.zeros(6, dtype=torch.float64)).start()
    try:
        yield v
    finally:
        v.stop()


def _joints_text(theta) -> str:
    # The status line as a reader sees it, from the joint values in degrees.
    return "Joints (deg): " + ", ".join(f"{math.degrees(float(t)):.1f}" for t in theta)


def test_the_page_draws_the_arm_and_follows_the_target(viewer):
    assert viewer.url_.startswith("http://127.0.0.1:")
    with open_page(viewer.url_) as page:
        assert wait_for_text(page, _joints_text([0.0] * 6))
        settle(page)
        png = canvas_png(page)
        # A blank canvas is one colour; the grid, the arm and the gizmo cover far more than 1 % of it.
        assert drawn_fraction(png) > 0.01
        goal_theta = torch.tensor([0.4, -0.9, 1.1, -0.3, 0.5, 0.2], dtype=torch.float64)
        goal = viewer.robot.fk_pose(goal_theta)
        # Through viser's own handle, as a drag from the page does, then the viewer's solve.
        viewer.target.position = goal[:3, 3].numpy()
        viewer.target.wxyz = _quaternion(goal[:3, :3])
        sol = viewer.solve_target()
        assert bool(sol.converged)
        shown = viewer.robot.fk_pose(torch.as_tensor(viewer.theta_))
        assert torch.allclose(shown, goal, atol=1e-6)
        assert [s.value for s in viewer.sliders] == pytest.approx(viewer.theta_.tolist(), abs=1e-9)
        assert wait_for_text(page, _joints_text(viewer.theta_))
        assert wait_for_text(page, "converged True")
        settle(page)
        assert canvas_png(page) != png  # the arm moved on the canvas


def _quaternion(rot: torch.Tensor) -> tuple[float, float, float, float]:
    # Shepperd's form of the rotation's unit quaternion (w, x, y, z), for a rotation whose trace is > -1.
    r = rot.tolist()
    w = math.sqrt(max(0.0, 1.0 + r[0][0] + r[1][1] + r[2][2])) / 2
    return (w, (r[2][1] - r[1][2]) / (4 * w), (r[0][2] - r[2][0]) / (4 * w), (r[1][0] - r[0][1]) / (4 * w))
