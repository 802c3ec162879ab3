"""Benchmark: IK accuracy on a simulated real arm after calibration, against the nominal URDF and a SciPy fit.

For each arm, a "real" arm is simulated from the nominal URDF: every joint origin on the chain moved by up to 2 mm
and 0.3° (uniform, per axis; the rotation about a random axis), every revolute joint's zero offset by up to 0.3°.
Case ``geometric`` is that arm; case ``deflection`` adds a configuration-dependent joint deflection, each joint
sagging by ``c · τ_j(θ) / L`` with ``τ = J_linᵀ g`` the gravity torque of a point load at the tool (``c`` =
0.05°, so the largest deflection is about 0.05°). 2000 measured poses of uniform joint samples, with 20 µm
position noise per axis and 2e-5 rad orientation noise, are fitted; then 500 new targets of the real arm (uniform
joint samples, noise-free) are solved with :class:`torchik.ik.PoseIK` on each robot, and the real arm's position
error at the returned joints is reported, for:

- ``nominal``: the nominal URDF;
- ``geometric``: ``calibrate(..., residual=None)`` (joint origins and zero offsets);
- ``calibrated``: ``calibrate(...)`` (geometric + the learned joint correction, chosen on a validation split);
- ``scipy``: a user's parametric fit, ``scipy.optimize.least_squares`` over every chain joint's origin (xyz, rpy)
  and every zero offset with its forward kinematics written in NumPy, then exported as a URDF and solved the same way.

Also timed: each fit, and IK at batch 500 and batch 1 on the calibrated robot against the nominal one
(same solver settings, same run), and ``update`` with 200 new samples against a full refit on all 2200.

Usage:
    python scripts/bench_calibration.py [--arms hp6 urdf/ur5.urdf] [--out benchmarks/bench_calibration.json]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from lxml import etree
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from torchik.calibration import calibrate, update
from torchik.ik import PoseIK
from torchik.robots import load_robot

F64 = torch.float64


# ------------------------------------------------------------------------------------------------ the real arm
def chain_joints(robot) -> list[str]:
    chain = robot.chain
    return [chain.find_frame(f).joint.name for f in chain.get_frame_names(exclude_fixed=False)[1:]]


def read_joints(text: bytes, names: list[str]) -> dict:
    root = etree.fromstring(text)
    out = {}
    for j in root.iter("joint"):
        if j.get("name") in names:
            o = j.find("origin")
            xyz = np.array([float(v) for v in ((o.get("xyz") if o is not None else None) or "0 0 0").split()])
            rpy = np.array([float(v) for v in ((o.get("rpy") if o is not None else None) or "0 0 0").split()])
            axis = j.find("axis")
            k = np.array([float(v) for v in (axis.get("xyz") if axis is not None else "1 0 0").split()])
            out[j.get("name")] = (j.get("type"), xyz, rpy, k / np.linalg.norm(k))
    return out


def write_joints(text: bytes, origins: dict) -> bytes:
    """``origins``: name -> (xyz, rotation matrix)."""
    root = etree.fromstring(text)
    for j in root.iter("joint"):
        if j.get("name") in origins:
            xyz, rot = origins[j.get("name")]
            o = j.find("origin")
            if o is None:
                o = etree.SubElement(j, "origin")
            o.set("xyz", " ".join(repr(float(v)) for v in xyz))
            o.set("rpy", " ".join(repr(float(v)) for v in Rotation.from_matrix(rot).as_euler("xyz")))
    return etree.tostring(root)


def real_arm(nominal, folder: Path, seed: int):
    rng = np.random.default_rng(seed)
    text = Path(nominal.urdf_path).read_bytes()
    joints = read_joints(text, chain_joints(nominal))
    origins = {}
    for name, (kind, xyz, rpy, k) in joints.items():
        rot = Rotation.from_euler("xyz", rpy).as_matrix() @ Rotation.from_rotvec(
            rng.uniform(-math.radians(0.3), math.radians(0.3), 3)).as_matrix()
        if kind in ("revolute", "continuous"):
            rot = rot @ Rotation.from_rotvec(k * rng.uniform(-math.radians(0.3), math.radians(0.3))).as_matrix()
        origins[name] = (xyz + rng.uniform(-2e-3, 2e-3, 3), rot)
    path = folder / f"real_{nominal.name}_{seed}.urdf"
    path.write_bytes(write_joints(text, origins))
    return load_robot(path, base_link=nominal.base_link, end_link=nominal.end_link)


def real_poses(real, theta: torch.Tensor, deflection: bool) -> torch.Tensor:
    if deflection:
        _, jac = real.pose_and_jacobian(theta)
        torque = -jac[:, 2, :]  # J_linᵀ g with g = (0, 0, -1)
        theta = theta + math.radians(0.05) * torque / real.reach
    return real.fk_pose(theta)


def uniform(robot, n: int, g: torch.Generator) -> torch.Tensor:
    lo, hi = robot.joint_limits.unbind(-1)
    return lo + (hi - lo) * torch.rand(n, robot.dof, generator=g, dtype=F64)


def noisy(poses: torch.Tensor, g: torch.Generator, pos_noise: float, rot_noise: float) -> torch.Tensor:
    out = poses.clone()
    out[:, :3, 3] += pos_noise * torch.randn(poses.shape[0], 3, generator=g, dtype=F64)
    w = rot_noise * torch.randn(poses.shape[0], 3, generator=g, dtype=F64)
    out[:, :3, :3] = torch.from_numpy(Rotation.from_rotvec(w.numpy()).as_matrix()) @ out[:, :3, :3]
    return out


# ------------------------------------------------------------------------------------------------ SciPy baseline
def scipy_fit(nominal, theta: torch.Tensor, poses: torch.Tensor, folder: Path):
    """What a user would write: NumPy FK over the URDF's joints with (xyz, rpy) of every origin and a zero offset
    per actuated joint as parameters, ``least_squares`` on position and orientation errors."""
    text = Path(nominal.urdf_path).read_bytes()
    names = chain_joints(nominal)
    joints = read_joints(text, names)
    actuated = [n for n in names if joints[n][0] != "fixed"]
    th = theta.numpy()
    meas_p = poses[:, :3, 3].numpy()
    meas_r = poses[:, :3, :3].numpy()

    def rot_axis(k, q):
        return Rotation.from_rotvec(np.outer(q, k)).as_matrix()

    def fk(x):
        pose_r = np.tile(np.eye(3), (len(th), 1, 1))
        pose_p = np.zeros((len(th), 3))
        for i, name in enumerate(names):
            kind, xyz, rpy, k = joints[name]
            dx = x[6 * i : 6 * i + 3]
            dr = x[6 * i + 3 : 6 * i + 6]
            r0 = Rotation.from_euler("xyz", rpy + dr).as_matrix()
            pose_p = pose_p + pose_r @ (xyz + dx)
            pose_r = pose_r @ r0
            if kind != "fixed":
                j = actuated.index(name)
                q = th[:, j] + x[6 * len(names) + j]
                if kind == "prismatic":
                    pose_p = pose_p + pose_r @ k * q[:, None]
                else:
                    pose_r = pose_r @ rot_axis(k, q)
        return pose_p, pose_r

    reach = float(nominal.reach)

    def residuals(x):
        p, r = fk(x)
        rot = Rotation.from_matrix(meas_r @ np.transpose(r, (0, 2, 1))).as_rotvec()
        return np.concatenate([(meas_p - p).ravel(), (rot * reach).ravel()])

    x0 = np.zeros(6 * len(names) + len(actuated))
    result = least_squares(residuals, x0, method="trf", x_scale="jac")
    x = result.x
    origins = {}
    for i, name in enumerate(names):
        kind, xyz, rpy, k = joints[name]
        rot = Rotation.from_euler("xyz", rpy + x[6 * i + 3 : 6 * i + 6]).as_matrix()
        if kind != "fixed":
            off = x[6 * len(names) + actuated.index(name)]
            if kind == "prismatic":
                xyz = xyz + rot @ k * off
            else:
                rot = rot @ rot_axis(k, np.array([off]))[0]
        origins[name] = (xyz + x[6 * i : 6 * i + 3], rot)
    path = folder / f"scipy_{nominal.name}.urdf"
    path.write_bytes(write_joints(text, origins))
    return load_robot(path, base_link=nominal.base_link, end_link=nominal.end_link), int(result.nfev)


# ------------------------------------------------------------------------------------------------ measurement
def ik_errors(robot, real, targets, target_theta, deflection: bool, seed: int) -> dict:
    solver = PoseIK(robot, seed=seed).fit()
    solver.solve(targets[:8])
    sol = solver.solve(targets)
    reached = real_poses(real, sol.theta, deflection)[:, :3, 3]
    err = (reached - targets[:, :3, 3]).norm(dim=-1).numpy() * 1e3
    ok = sol.converged.numpy()
    return {"solver": solver, "converged": float(ok.mean()), "median_mm": float(np.median(err[ok])),
            "p95_mm": float(np.percentile(err[ok], 95)), "max_mm": float(err[ok].max())}


def best_time(fn, repeats: int) -> float:
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arms", nargs="+", default=["hp6", "urdf/ur5.urdf"])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--targets", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default="benchmarks/bench_calibration.json")
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="torchik_bench_calibration_"))
    results = {"date": time.strftime("%Y-%m-%d"), "machine": platform.processor() or platform.machine(),
               "torch": torch.__version__, "cases": []}
    rows = []
    for arm in args.arms:
        nominal = load_robot(arm)
        real = real_arm(nominal, folder, seed=1)
        for deflection in (False, True):
            g = torch.Generator().manual_seed(0)
            theta = uniform(nominal, args.samples, g)
            poses = noisy(real_poses(real, theta, deflection), g, 20e-6, 2e-5)
            target_theta = uniform(nominal, args.targets, g)
            targets = real_poses(real, target_theta, deflection)
            case = {"arm": nominal.name, "case": "deflection" if deflection else "geometric", "models": {}}
            t = time.perf_counter()
            geometric = calibrate(nominal, theta, poses, residual=None)
            case["fit_s_geometric"] = time.perf_counter() - t
            t = time.perf_counter()
            full = calibrate(nominal, theta, poses)
            case["fit_s_calibrated"] = time.perf_counter() - t
            case["residual"] = full.report.residual.get("model")
            t = time.perf_counter()
            baseline, nfev = scipy_fit(nominal, theta, poses, folder)
            case["fit_s_scipy"], case["scipy_nfev"] = time.perf_counter() - t, nfev
            solvers = {}
            for name, robot in (("nominal", nominal), ("geometric", geometric), ("calibrated", full), ("scipy", baseline)):
                r = ik_errors(robot, real, targets, target_theta, deflection, seed=0)
                solvers[name] = r.pop("solver")
                case["models"][name] = r
                rows.append((nominal.name, case["case"], name, r))
            # IK speed on the calibrated robot against the nominal one, same run
            b500 = {n: best_time(lambda s=solvers[n]: s.solve(targets), args.repeats) for n in ("nominal", "calibrated")}
            b1 = {n: best_time(lambda s=solvers[n]: [s.solve(targets[i : i + 1]) for i in range(20)], args.repeats) / 20
                  for n in ("nominal", "calibrated")}
            case["ik_us_per_query_b500"] = {n: 1e6 * v / len(targets) for n, v in b500.items()}
            case["ik_us_b1"] = {n: 1e6 * v for n, v in b1.items()}
            case["ik_ratio_b500"] = b500["calibrated"] / b500["nominal"]
            case["ik_ratio_b1"] = b1["calibrated"] / b1["nominal"]
            # update with 200 new samples against a full refit on all of them
            new_theta = uniform(nominal, 200, g)
            new_poses = noisy(real_poses(real, new_theta, deflection), g, 20e-6, 2e-5)
            t = time.perf_counter()
            update(full, new_theta, new_poses)
            case["update_s"] = time.perf_counter() - t
            t = time.perf_counter()
            calibrate(nominal, torch.cat([theta, new_theta]), torch.cat([poses, new_poses]))
            case["refit_s"] = time.perf_counter() - t
            results["cases"].append(case)
            print(f"{nominal.name} {case['case']}: fit {case['fit_s_calibrated']:.1f} s (geometric "
                  f"{case['fit_s_geometric']:.1f} s, scipy {case['fit_s_scipy']:.1f} s); IK calibrated/nominal "
                  f"{case['ik_ratio_b500']:.2f}x at batch 500, {case['ik_ratio_b1']:.2f}x at batch 1; update "
                  f"{case['update_s']:.2f} s vs refit {case['refit_s']:.2f} s", flush=True)
    print()
    print(f"{'arm':<10} {'case':<11} {'model':<11} {'solved':>7} {'median mm':>10} {'p95 mm':>9} {'max mm':>9}")
    for arm, case, name, r in rows:
        print(f"{arm:<10} {case:<11} {name:<11} {100 * r['converged']:6.1f}% {r['median_mm']:10.4f} "
              f"{r['p95_mm']:9.4f} {r['max_mm']:9.4f}")
    print("\nMarkdown:\n")
    print("| arm | case | nominal URDF | geometric | geometric + residual | SciPy least squares | fit s (ours / SciPy) | IK calibrated ÷ nominal, batch 500 / 1 | update (200 new) / refit s |")
    print("|---|---|---|---|---|---|---|---|---|")
    for case in results["cases"]:
        m = case["models"]
        cell = {n: f"{m[n]['median_mm']:.4f} / {m[n]['p95_mm']:.4f}" for n in m}
        print(f"| {case['arm']} | {case['case']} | {cell['nominal']} | {cell['geometric']} | {cell['calibrated']} | "
              f"{cell['scipy']} | {case['fit_s_calibrated']:.1f} / {case['fit_s_scipy']:.1f} | "
              f"{case['ik_ratio_b500']:.2f} / {case['ik_ratio_b1']:.2f} | {case['update_s']:.1f} / {case['refit_s']:.1f} |")
    Path(args.out).write_text(json.dumps(results, indent=2))
    print(f"\nwritten to {args.out}")


if __name__ == "__main__":
    main()
