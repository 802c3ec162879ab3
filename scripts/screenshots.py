"""The screenshots of docs/guides/viewer.md, taken in headless Chromium with the browser test's helper
(``tests/viz_browser.py``), and the ``plot_arm`` figures of the pose-IK, motion and calibration guides.

Usage: ``python scripts/screenshots.py [--out docs/guides/img]`` (needs the ``viz`` extra, Playwright and Debian's
``chromium``; the figures alone need only matplotlib: ``--figures-only``).
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "collision"
PANDA = DATA / "example-robot-data/robots/panda_description/urdf/panda.urdf"
PANDA_SRDF = DATA / "example-robot-data/robots/panda_description/srdf/panda.srdf"
PANDA_THETA = [0.3, -0.4, 0.0, -2.0, 0.0, 1.8, 0.8]
UR5_THETA = [0.4, -1.2, 1.4, -0.8, -1.2, 0.3]


def _panda_cell():
    from torchik.collision import CollisionModel, Scene
    from torchik.robots import load_robot

    robot = load_robot(PANDA, end_link="panda_hand_tcp")
    model = CollisionModel.from_urdf(robot, PANDA, package_dirs=[DATA], srdf=PANDA_SRDF, budget=0.02)
    box = torch.eye(4, dtype=torch.float64)
    box[:3, 3] = torch.tensor([0.5, 0.3, 0.25])
    scene = Scene().add_halfspace([0.0, 0.0, 1.0], -0.3).add_box([0.25, 0.25, 0.3], box)
    return robot, model, scene


def _calibration():
    """A UR5 whose shoulder sits 2 mm higher and whose elbow is 1 mrad off (the calibration guide's stand-in)."""
    from torchik.calibration import calibrate
    from torchik.robots import load_robot

    nominal = load_robot("ur5")
    gen = torch.Generator().manual_seed(0)
    theta = torch.rand(200, 6, dtype=torch.float64, generator=gen) * 4 - 2
    shift = torch.eye(4, dtype=torch.float64)
    shift[2, 3] = 0.002
    bent = theta.clone()
    bent[:, 2] += 1e-3
    poses = shift @ nominal.fk_pose(bent)
    return nominal, theta, poses, calibrate(nominal, theta, poses, holdout=0.2, residual=None)


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100, bbox_inches="tight")
    return buffer.getvalue()


def figures(out: Path) -> None:
    """The plot_arm figures of the pose-IK, motion and calibration guides."""
    import matplotlib.pyplot as plt

    from torchik._io import write_bytes
    from torchik.collision.plot import frame_box
    from torchik.ik import PoseIK
    from torchik.robots import load_robot
    from torchik.viz import plot_arm, read_arm

    robot = load_robot("ur5")
    arm = read_arm(robot)
    solver = PoseIK(robot, prototypes=256, seed=0).fit()
    theta = torch.tensor(UR5_THETA, dtype=torch.float64)
    every = solver.solve_all(robot.fk_pose(theta))
    fig = plot_arm(robot, theta, arm=arm, title="UR5: the 8 solve_all branches of one pose")
    ax = fig.axes[0]
    for q in every.theta[every.converged]:
        if not torch.allclose(q, theta, atol=1e-6):
            plot_arm(robot, q, ax=ax, arm=arm, frames=False, colour="0.6", alpha=0.25, title="")
    ax.set_title(f"UR5: the {int(every.converged.sum())} solve_all branches of one pose")
    write_bytes(out / "pose_ik_branches.png", _png(fig))
    plt.close(fig)

    # motion: a straight tool line followed by solve_path, every fifth pose drawn
    start = robot.fk_pose(theta)
    line = start.repeat(40, 1, 1)
    line[:, 1, 3] += torch.linspace(0.0, 0.35, 40, dtype=torch.float64)
    path = solver.solve_path(line, theta)
    fig = plot_arm(robot, path.theta[-1], arm=arm, title="")
    ax = fig.axes[0]
    for q in path.theta[:-1:5]:
        plot_arm(robot, q, ax=ax, arm=arm, frames=False, colour="0.55", alpha=0.2, title="")
    tool = robot.fk_pose(path.theta)[:, :3, 3].numpy()
    ax.plot(tool[:, 0], tool[:, 1], tool[:, 2], color="tab:blue", linewidth=2)
    ax.set_title(f"solve_path along a 35 cm line: {int(path.jump.sum())} jumps")
    write_bytes(out / "motion_path.png", _png(fig))
    plt.close(fig)

    nominal, readings, _, cal = _calibration()
    where = np.asarray(cal.report.positions["train"])
    errors = {k: np.asarray(cal.report.errors[f"train/{k}"][0]) * 1e3 for k in ("nominal", "calibrated")}
    top = float(errors["nominal"].max())
    fig = plt.figure(figsize=(11, 5.5))
    for i, (label, shown) in enumerate((("nominal URDF", nominal), ("calibrated", cal))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        plot_arm(shown, theta, ax=ax, arm=arm, title="")
        dots = ax.scatter(where[:, 0], where[:, 1], where[:, 2], c=errors["nominal" if i == 0 else "calibrated"],
                          cmap="viridis", vmin=0.0, vmax=top, s=8)
        frame_box(ax, np.vstack([where, robot.fk_pose(theta)[None, :3, 3].numpy()]))
        median = float(np.median(errors["nominal" if i == 0 else "calibrated"]))
        ax.set_title(f"{label}: median error {median:.3f} mm")
    fig.colorbar(dots, ax=fig.axes, shrink=0.6, label="position error of each measured pose (mm)")
    write_bytes(out / "calibration_arm.png", _png(fig))
    plt.close(fig)
    print(f"wrote {out}/pose_ik_branches.png, motion_path.png, calibration_arm.png")


def screenshots(out: Path) -> None:
    """The viewer's page in headless Chromium: the Panda with its branches, then its cover and scene; a calibration."""
    sys.path.insert(0, str(ROOT / "tests"))
    from viz_browser import browser_missing, open_page, settle, wait_for_text

    from torchik._io import write_bytes
    from torchik.ik import PoseIK
    from torchik.viz import Viewer

    missing = browser_missing()
    if missing is not None:
        raise SystemExit(f"screenshots: {missing}")
    robot, model, scene = _panda_cell()
    solver = PoseIK(robot, prototypes=512, seed=0, collision=model).fit()
    theta = torch.tensor(PANDA_THETA, dtype=torch.float64)
    with Viewer(robot, solver, scene, package_dirs=[DATA], theta=theta, port=0) as viewer:
        with open_page(viewer.url_, width=1280, height=800) as page:
            viewer.move_target(robot.fk_pose(theta).numpy())
            viewer.show_branches()
            assert wait_for_text(page, "branch(es)")
            settle(page, 4)
            write_bytes(out / "viewer_branches.png", page.screenshot())
            viewer.cover_toggle.value = True
            viewer.hide_branches()
            settle(page, 4)
            write_bytes(out / "viewer_cover.png", page.screenshot())
    nominal, _, _, cal = _calibration()
    with Viewer(cal, theta=torch.tensor(UR5_THETA, dtype=torch.float64), port=0) as viewer:
        with open_page(viewer.url_, width=1280, height=1000) as page:
            assert wait_for_text(page, "Calibration")
            settle(page, 4)
            write_bytes(out / "viewer_calibration.png", page.screenshot())
    print(f"wrote {out}/viewer_branches.png, viewer_cover.png, viewer_calibration.png")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "guides" / "img"))
    parser.add_argument("--figures-only", action="store_true", help="only the plot_arm figures (no browser)")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    out = Path(args.out)
    figures(out)
    if not args.figures_only:
        screenshots(out)


if __name__ == "__main__":
    main()
