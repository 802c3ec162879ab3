"""Calibration: learn a UR5 as it is from measured poses, then solve IK on the real arm.

The "real" arm here is simulated: the nominal URDF with every joint origin moved by up to 2 mm / 0.3° and every
zero offset by up to 0.3°, its shoulder and elbow sagging with the configuration (a deflection no URDF holds),
measured with 20 µm of noise. On a real robot, ``theta`` are the controller's joint readings and ``poses`` the
tracker's measurements of the tool (:func:`torchik.calibration.read_measurements` reads them from CSV or NPZ).

Run:  python examples/calibration.py [--samples 1500] [--out ur5_cal.pt]
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np
import torch
from lxml import etree
from scipy.spatial.transform import Rotation

from torchik.calibration import calibrate, load_calibration
from torchik.ik import PoseIK
from torchik.robots import load_robot


def simulated_real_arm(nominal, folder: Path, seed: int = 1):
    """The nominal URDF with its joint origins and zero offsets moved (what calibration has to find)."""
    rng = np.random.default_rng(seed)
    root = etree.fromstring(Path(nominal.urdf_path).read_bytes())
    for joint in root.iter("joint"):
        origin = joint.find("origin")
        xyz = np.array([float(v) for v in origin.get("xyz", "0 0 0").split()]) + rng.uniform(-2e-3, 2e-3, 3)
        rot = Rotation.from_euler("xyz", [float(v) for v in origin.get("rpy", "0 0 0").split()])
        rot = rot * Rotation.from_rotvec(rng.uniform(-1, 1, 3) * math.radians(0.3))
        if joint.get("type") == "revolute":
            axis = np.array([float(v) for v in joint.find("axis").get("xyz").split()])
            rot = rot * Rotation.from_rotvec(axis * rng.uniform(-1, 1) * math.radians(0.3))
        origin.set("xyz", " ".join(repr(float(v)) for v in xyz))
        origin.set("rpy", " ".join(repr(float(v)) for v in rot.as_euler("xyz")))
    path = folder / "real_ur5.urdf"
    path.write_bytes(etree.tostring(root))
    real = load_robot(path)

    def measure(theta: torch.Tensor) -> torch.Tensor:
        sag = math.radians(0.05) * torch.cos(theta[:, 1] + theta[:, 2])   # elbow and shoulder sag
        q = theta.clone()
        q[:, 1] += sag + math.radians(0.05) * torch.cos(theta[:, 1])
        q[:, 2] += sag
        return real.fk_pose(q)

    return measure


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=1500, help="measured poses (default 1500)")
    parser.add_argument("--out", default=None, help="save the calibration here (default: a temporary folder)")
    args = parser.parse_args(argv)

    folder = Path(tempfile.mkdtemp())
    nominal = load_robot("urdf/ur5.urdf")
    measure = simulated_real_arm(nominal, folder)
    g = torch.Generator().manual_seed(0)
    lo, hi = nominal.joint_limits.unbind(-1)
    theta = lo + (hi - lo) * torch.rand(args.samples, 6, generator=g, dtype=torch.float64)
    poses = measure(theta)
    poses[:, :3, 3] += 20e-6 * torch.randn(args.samples, 3, generator=g, dtype=torch.float64)  # tracker noise

    cal = calibrate(nominal, theta, poses, holdout=0.2)
    print(cal.report.summary())
    out = Path(args.out) if args.out else folder / "ur5_cal.pt"
    cal.save(out, overwrite=True)
    cal = load_calibration(out)                  # what a controller process would do

    # IK on the real arm: the targets are poses the real arm reaches at joints we know
    q_true = lo + (hi - lo) * torch.rand(200, 6, generator=g, dtype=torch.float64)
    targets = measure(q_true)
    for name, robot in (("nominal URDF", nominal), ("calibrated", cal)):
        sol = PoseIK(robot, prototypes=512, seed=0).fit().solve(targets)
        err = (measure(sol.theta)[:, :3, 3] - targets[:, :3, 3]).norm(dim=-1) * 1e3
        print(f"IK with the {name:<13}: real-arm position error median {err.median():.4f} mm, "
              f"95th percentile {err.quantile(0.95):.4f} mm ({int(sol.converged.sum())}/200 converged)")


if __name__ == "__main__":
    main()
