"""Benchmark: full 6-D pose IK within joint limits, torchik against TRAC-IK and pytorch-kinematics.

For each arm (UR5, PUMA 560, Motoman HP6, KUKA LBR iiwa 14) it draws ``--n`` poses from uniform joint samples
within the limits and measures, side by side in one run:

* the success rate: the answer's forward kinematics within 1e-5 m and 1e-4 rad of the target, and every
  joint within its limits (checked here with torchik's float64 forward kinematics, the same for all solvers);
* microseconds per query: torchik at batch 1 (median over ``--single`` queries) and at batch ``--n`` (the best of
  three calls after a warm-up call); TRAC-IK
  (pytracik, one pose per call, 5 ms timeout, eps 1e-5, seeded at the middle of the limits: mean over all
  poses); pytorch-kinematics ``PseudoInverseIK`` (the same mid-limit seed, 1e-5 m / 1e-4 rad, at batch 1
  and batch ``--n``);
* for the UR5, the PUMA and two arms that no setting was tuned on (``unseen6r``: random 6R arms with a spherical
  wrist and parallel second and third axes, the family EAIK solves in closed form; ``--unseen`` seeds them): the
  recall of ``PoseIK.solve_all`` (timed at batch 100; ``--rounds`` passes over the poses, each followed by one of
  EAIK's, and the fastest of each reported, by wall and by CPU time) against EAIK's analytic solutions that lie
  within the limits (an EAIK solution counts as found when a torchik solution equals it within 1e-3 rad in every
  joint, modulo 2π; its least-squares approximations, ``is_LS``, are left out);
* the time to the first ``near`` answer: ``fit`` with default settings plus the first ``solve(T, near=q)`` in the
  same process, and a fresh process's ``PoseIK.load`` plus its first ``near`` (wall and CPU time; the fresh
  process's imports are not counted).

torchik runs on both backends of one fitted solver, the compiled one (numba) and the torch one, with the share of
targets on which the torch backend returns the compiled one's branch (within 1e-5 rad), and torchik's batch with
``--parallel`` threads as a separate column.

Run ``PYTHONPATH=. python scripts/bench_pose_ik.py`` (``--n 200`` for a quick look). It prints a table and
writes ``results/bench_pose_ik.json``. The main columns run every solver on one thread (``--threads``): TRAC-IK
is single-threaded, pytorch-kinematics and torchik get ``torch.set_num_threads(1)``, which torchik's compiled
kernel follows. Absolute times depend on the machine's load, the ratios measured in the same run are what to
compare.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import torch

from torchik.data import make_dataset
from torchik import _numba
from torchik.ik import PoseIK
from torchik.robots import builtin_urdf_path, load_robot

ROOT = Path(__file__).resolve().parents[1]
ARMS = {
    "ur5": ROOT / "urdf" / "ur5.urdf",
    "puma560": builtin_urdf_path("puma560"),
    "hp6": builtin_urdf_path("hp6"),
    "iiwa14": ROOT / "urdf" / "iiwa14.urdf",
    "irb120": ROOT / "tests" / "data" / "vendor" / "irb120.urdf",
    "lrmate200id": ROOT / "tests" / "data" / "vendor" / "lrmate200id.urdf",
    "j2s6s200": ROOT / "tests" / "data" / "vendor" / "j2s6s200.urdf",
}
END_LINKS = {"irb120": "tool0", "lrmate200id": "tool0", "j2s6s200": "j2s6s200_end_effector"}
"""The tip of the arms whose URDF is a tree (tests/data/vendor: kinematics only)."""
EAIK_ARMS = ("ur5", "puma560", "unseen6r", "irb120", "lrmate200id", "j2s6s200")
PARTS = ("solve", "solve_all", "first_near")
POS_TOL, ROT_TOL = 1e-5, 1e-4
TRACIK_TIMEOUT_S, TRACIK_EPS = 0.005, 1e-5
ROUNDS = 5  # solve_all and EAIK passes, in turn; the fastest of each is reported
UNSEEN_LIMITS = (math.pi, 2 * math.pi, 2.5)  # the joint limits an unseen arm draws from (symmetric, rad)
SETTINGS: dict = {}  # --settings: IKSettings overrides for every solver of the run (default: none)


def unseen_6r_urdf(seed: int) -> str:
    """A random 6R arm that no setting was tuned on, in the family EAIK solves in closed form: the first two joints'
    origins and axes drawn at random (axes near right angles, tilted by up to 0.3 rad), the third axis parallel to
    the second, a spherical wrist (the last three axes through one point), limits drawn from
    :data:`UNSEEN_LIMITS`. Each joint turns about its child frame's z axis."""
    rng = np.random.default_rng(seed)
    limits = rng.choice(UNSEEN_LIMITS, size=6)
    origins = []
    for i in range(3):
        xyz = rng.uniform(-0.4, 0.4, 3) + (np.array([0.0, 0.0, 0.2]) if i == 0 else 0.0)
        rpy = rng.choice([math.pi / 2, -math.pi / 2], size=3) + rng.uniform(-0.3, 0.3, 3)
        if i == 2:  # parallel to the second axis
            rpy = np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi)])
        origins.append((xyz, rpy))
    origins.append((rng.uniform(-0.3, 0.3, 3), rng.uniform(-1.0, 1.0, 3)))
    origins.append((np.zeros(3), np.array([math.pi / 2 + rng.uniform(-0.3, 0.3), 0.0, 0.0])))
    origins.append((np.zeros(3), np.array([-math.pi / 2 + rng.uniform(-0.3, 0.3), 0.0, 0.0])))

    def vec(v):
        return " ".join(f"{x:.6f}" for x in v)

    parts = [f'<?xml version="1.0"?>\n<robot name="unseen6r_{seed}">']
    parts += [f'  <link name="link{i}"/>' for i in range(8)]
    for i, ((xyz, rpy), lim) in enumerate(zip(origins, limits)):
        parts.append(
            f'  <joint name="joint{i + 1}" type="revolute"><parent link="link{i}"/><child link="link{i + 1}"/>'
            f'<origin xyz="{vec(xyz)}" rpy="{vec(rpy)}"/><axis xyz="0 0 1"/>'
            f'<limit lower="{-lim:.6f}" upper="{lim:.6f}" effort="1" velocity="1"/></joint>'
        )
    parts.append(f'  <joint name="tool0_joint" type="fixed"><parent link="link6"/><child link="link7"/>'
                 f'<origin xyz="0 0 {rng.uniform(0.05, 0.15):.6f}" rpy="0 0 0"/></joint>')
    return "\n".join(parts + ["</robot>", ""])


def first_near(robot, path: str, seed: int, end_link: str | None = None) -> dict:
    """Seconds to the first ``near`` answer: fit (default settings) plus the first ``solve(T, near=q)``, and a fresh
    process's load plus its first ``near`` (wall and CPU; the fresh process's imports not counted)."""
    import subprocess
    import sys
    import tempfile

    mid = robot.joint_limits.mean(dim=-1)[None]
    target = robot.fk_pose(mid + 0.1)
    start, cpu = time.perf_counter(), time.process_time()
    solver = PoseIK(robot, seed=seed, **SETTINGS).fit()
    fit_s, fit_cpu = time.perf_counter() - start, time.process_time() - cpu
    solver.solve(target, near=mid)
    row = {"fit_s": fit_s, "fit_cpu_s": fit_cpu, "fit_and_first_near_s": time.perf_counter() - start,
           "fit_and_first_near_cpu_s": time.process_time() - cpu}
    with tempfile.TemporaryDirectory() as folder:
        saved = Path(folder) / "solver.pt"
        solver.save(saved)
        row["file_mb"] = saved.stat().st_size / 1e6
        code = (
            "import json, sys, time, torch\n"
            "torch.set_num_threads(1)\n"
            "from torchik.ik import PoseIK\n"
            "from torchik.robots import load_robot\n"
            f"robot = load_robot({str(path)!r}, end_link={end_link!r})\n"
            "mid = robot.joint_limits.mean(dim=-1)[None]\n"
            "target = robot.fk_pose(mid + 0.1)\n"
            "start, cpu = time.perf_counter(), time.process_time()\n"
            f"solver = PoseIK.load({str(saved)!r}, robot)\n"
            "load_s = time.perf_counter() - start\n"
            "solver.solve(target, near=mid)\n"
            "print(json.dumps({'load_s': load_s, 'load_and_first_near_s': time.perf_counter() - start, "
            "'load_and_first_near_cpu_s': time.process_time() - cpu}))\n"
        )
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                             env={**__import__("os").environ, "OMP_NUM_THREADS": "1"})
        row.update(json.loads(out.stdout.strip().splitlines()[-1]))
    return row


def success(robot, theta: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Whether each answer reaches its target within 1e-5 m / 1e-4 rad and lies within the limits."""
    finite = torch.isfinite(theta).all(dim=-1)
    theta = theta.nan_to_num(0.0)
    pose = robot.fk_pose(theta)
    pos = (pose[..., :3, 3] - target[..., :3, 3]).norm(dim=-1)
    # ‖R − R*‖_F = 2√2 sin(φ/2): accurate for small angles, unlike the arc cosine of the trace.
    chord = (pose[..., :3, :3] - target[..., :3, :3]).flatten(-2).norm(dim=-1) / (2 * math.sqrt(2))
    angle = 2 * torch.asin(chord.clamp(max=1.0))
    lo, hi = robot.joint_limits.unbind(-1)
    inside = ((theta >= lo) & (theta <= hi)).all(dim=-1)
    return finite & (pos <= POS_TOL) & (angle <= ROT_TOL) & inside


def _median_us(fn, queries) -> float:
    times = []
    for q in queries:
        start = time.perf_counter()
        fn(q)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e6


def _mean_us(fn, queries) -> float:
    start = time.perf_counter()
    for q in queries:
        fn(q)
    return (time.perf_counter() - start) / len(queries) * 1e6


def bench_torchik(robot, target: torch.Tensor, single: int, seed: int, parallel: int) -> tuple[dict, PoseIK]:
    """Each backend of one fitted solver: success, time at batch 1 and batch n, and agreement with the compiled one."""
    start = time.perf_counter()
    solver = PoseIK(robot, seed=seed, **SETTINGS).fit()
    fit_s = time.perf_counter() - start
    s = solver.settings
    row = {"fit_s": fit_s, "prototypes": int(solver.feature_.shape[0]), "tol_m": s.tol, "rot_tol_rad": s.rot_tol}
    backends = ["compiled", "torch"] if _numba.ENV_ENABLED else ["torch"]
    answers = {}
    for backend in backends:
        solver.backend = backend
        solver.solve(target[:10])  # warm-up (compilation or first-call allocations, seed tables)
        solver.solve(target[:1])
        sol = solver.solve(target)  # and one call of the timed size
        wall = cpu_time = math.inf
        for _ in range(3):  # the best of three calls
            start, cpu = time.perf_counter(), time.process_time()
            sol = solver.solve(target)
            wall = min(wall, time.perf_counter() - start)
            cpu_time = min(cpu_time, time.process_time() - cpu)
        answers[backend] = sol
        queries = [target[i : i + 1] for i in range(min(single, len(target)))]
        row[backend] = {
            "us_batch_n": wall / target.shape[0] * 1e6,
            "cpu_us_batch_n": cpu_time / target.shape[0] * 1e6,
            "success": (success(robot, sol.theta, target) & sol.converged).double().mean().item(),
            "us_batch1_median": _median_us(lambda t: solver.solve(t), queries),
            "us_batch1_mean": _mean_us(lambda t: solver.solve(t), queries),
            "seeds_mean": sol.seeds.double().mean().item(),
            "iterations_mean": sol.iterations.double().mean().item(),
        }
    if len(answers) == 2:
        a, b = answers["compiled"], answers["torch"]
        row["torch"]["same_branch_as_compiled"] = ((a.theta - b.theta).abs().amax(-1) <= 1e-5).double().mean().item()
        row["torch"]["same_seed_as_compiled"] = (a.seeds == b.seeds).double().mean().item()
    solver.backend = backends[0]
    if _numba.ENV_ENABLED and parallel > 1:
        threads = torch.get_num_threads()
        torch.set_num_threads(parallel)
        try:
            solver.solve(target)
            wall = math.inf
            for _ in range(3):
                start = time.perf_counter()
                solver.solve(target)
                wall = min(wall, time.perf_counter() - start)
            row["compiled"]["us_batch_n_parallel"] = wall / target.shape[0] * 1e6
            row["compiled"]["parallel_threads"] = _numba.threads()
        finally:
            torch.set_num_threads(threads)
    main = row[backends[0]]
    for key in ("us_batch_n", "cpu_us_batch_n", "success", "us_batch1_median", "us_batch1_mean"):
        row[key] = main[key]
    return row, solver


def _root_link(urdf_text: str) -> str:
    tree = ET.fromstring(urdf_text)
    children = {j.find("child").get("link") for j in tree.iter("joint")}
    return next(link.get("name") for link in tree.iter("link") if link.get("name") not in children)


def bench_tracik(robot, urdf_text: str, target: torch.Tensor) -> dict:
    import pytracik
    from scipy.spatial.transform import Rotation

    solver = pytracik.TRAC_IK(
        _root_link(urdf_text), robot.end_link, urdf_text, TRACIK_TIMEOUT_S, TRACIK_EPS, pytracik.SolveType.Speed
    )
    seed = robot.joint_limits.mean(dim=-1).numpy()
    poses = target.numpy()
    quats = Rotation.from_matrix(poses[:, :3, :3]).as_quat()  # x, y, z, w
    theta = np.full((len(poses), robot.dof), np.nan)
    start, cpu = time.perf_counter(), time.process_time()
    for i, (pose, q) in enumerate(zip(poses, quats)):
        # pytracik.ik(solver, seed, x, y, z, qx, qy, qz, qw) -> [status, q1..qn]; status < 0: no solution.
        out = pytracik.ik(solver, seed, *pose[:3, 3], *q)
        if out[0] >= 0:
            theta[i] = out[1:]
    per_solve = (time.perf_counter() - start) / len(poses) * 1e6
    cpu_per_solve = (time.process_time() - cpu) / len(poses) * 1e6
    ok = success(robot, torch.from_numpy(theta), target)
    return {"success": ok.double().mean().item(), "us_per_solve": per_solve, "cpu_us_per_solve": cpu_per_solve}


def _pk_chain(urdf_text: str, end_link: str):
    import pytorch_kinematics as pk

    return pk.build_serial_chain_from_urdf(urdf_text, end_link).to(dtype=torch.float64)


def bench_pk(robot, urdf_text: str, target: torch.Tensor, single: int) -> dict:
    import pytorch_kinematics as pk

    chain = _pk_chain(urdf_text, robot.end_link)
    seed = robot.joint_limits.mean(dim=-1)[None]
    # One solver object, built outside the timed calls (it only holds the chain and the seed).
    ik = pk.PseudoInverseIK(
        chain, pos_tolerance=POS_TOL, rot_tolerance=ROT_TOL, retry_configs=seed, joint_limits=robot.joint_limits,
        max_iterations=50, early_stopping_any_converged=True,
    )

    def solve(poses: torch.Tensor) -> torch.Tensor:
        sol = ik.solve(pk.Transform3d(matrix=poses, dtype=torch.float64))
        return sol.solutions[:, 0]

    solve(target[:2])
    start = time.perf_counter()
    theta = solve(target)
    batch_us = (time.perf_counter() - start) / target.shape[0] * 1e6
    ok = success(robot, theta, target)
    single_us = _median_us(solve, [target[i : i + 1] for i in range(min(single, len(target)))])
    return {"success": ok.double().mean().item(), "us_batch1_median": single_us, "us_batch_n": batch_us}


def _eaik_robot(robot):
    """EAIK's model of ``robot`` from torchik's own float64 chain (pytorch-kinematics parses URDF origins in
    float32, 1e-7 m off, which made EAIK flag every solution of an arm with random angles a least-squares one):
    the frame of each joint at zero, turned so that its axis is z (EAIK's joint axis), and the end frame."""
    from eaik.IK_Homogeneous import HomogeneousRobot

    origins, joint, axis, _ = robot.serial_chain_arrays()
    pose, frames = np.eye(4), []
    for step in range(len(joint)):
        pose = pose @ origins[step]
        if joint[step] >= 0:
            z = axis[joint[step]] / np.linalg.norm(axis[joint[step]])
            x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
            x /= np.linalg.norm(x)
            turn = np.eye(4)
            turn[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
            frames.append(pose @ turn)
    return HomogeneousRobot(np.stack(frames + [pose]))


def _in_limits_mod_2pi(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray | None:
    """A representative of q (mod 2π per joint) within the limits, or None."""
    out = q.copy()
    for j in range(len(q)):
        shift = lo[j] + np.mod(q[j] - lo[j], 2 * np.pi)
        if shift > hi[j]:
            return None
        out[j] = shift
    return out


def eaik_recall(robot, urdf_text: str, solver, target: torch.Tensor) -> dict:
    eaik = _eaik_robot(robot)
    lo, hi = (t.numpy() for t in robot.joint_limits.unbind(-1))
    solver.solve_all(target[:2], max_solutions=8)  # warm-up (the sibling table comes with the fitted solver)
    # Passes of both solvers in turn, ROUNDS of each: the machine's speed drifts (EAIK's time per pose varied
    # 2x between runs minutes apart), so each takes its fastest pass and the ratio is of passes run side by side.
    # CPU time (one thread each) is less disturbed by other processes on a shared machine than wall time.
    all_us = eaik_us = all_cpu = eaik_cpu = math.inf
    n = target.shape[0]
    for _ in range(ROUNDS):
        start, cpu = time.perf_counter(), time.process_time()
        parts = [solver.solve_all(target[i : i + 100], max_solutions=8) for i in range(0, n, 100)]
        all_us = min(all_us, (time.perf_counter() - start) / n * 1e6)  # at batch 100, as stated
        all_cpu = min(all_cpu, (time.process_time() - cpu) / n * 1e6)
        start, cpu = time.perf_counter(), time.process_time()
        results = [eaik.IK(pose) for pose in target.numpy()]
        eaik_us = min(eaik_us, (time.perf_counter() - start) / n * 1e6)
        eaik_cpu = min(eaik_cpu, (time.process_time() - cpu) / n * 1e6)
    theta = torch.cat([p.theta for p in parts])
    valid = torch.cat([p.converged for p in parts])
    found = total = 0
    analytic_counts = []
    for i, res in enumerate(results):
        refs = []
        for q, ls in zip(res.Q, res.is_LS):
            rep = None if ls else _in_limits_mod_2pi(np.asarray(q), lo, hi)
            if rep is not None and bool(success(robot, torch.from_numpy(rep)[None], target[i : i + 1])[0]):
                refs.append(rep)
        analytic_counts.append(len(refs))
        mine = theta[i][valid[i]].numpy()
        for ref in refs:
            total += 1
            if len(mine):
                diff = np.abs(np.mod(mine - ref + np.pi, 2 * np.pi) - np.pi).max(axis=-1)
                found += bool((diff < 1e-3).any())
    # solve(T, near=q) from a random q within the limits: is the answer the nearest of EAIK's in-limit solutions
    # (each revolute joint moved by 2π towards q where the limits allow)?
    g = torch.Generator().manual_seed(7)
    lo_t, hi_t = robot.joint_limits.unbind(-1)
    q = lo_t + (hi_t - lo_t) * torch.rand(target.shape[0], robot.dof, generator=g, dtype=torch.float64)
    solver.solve(target[:2], near=q[:2])
    start = time.perf_counter()
    near = solver.solve(target, near=q)
    near_us = (time.perf_counter() - start) / target.shape[0] * 1e6
    nearest_ok = counted = 0
    continuous = np.array([t == "continuous" for t in robot.joint_types])

    def distance(a, b):  # the solver's: Euclidean, continuous joints wrapped (θ and θ ± 2π are one configuration)
        d = np.asarray(a) - np.asarray(b)
        return float(np.linalg.norm(np.where(continuous, np.mod(d + np.pi, 2 * np.pi) - np.pi, d)))

    for i, res in enumerate(results):
        best = math.inf
        for sol, ls in zip(res.Q, res.is_LS):
            if ls:
                continue
            cand = np.asarray(sol) + 2 * np.pi * np.round((q[i].numpy() - np.asarray(sol)) / (2 * np.pi))
            cand = np.where(cand > hi, cand - 2 * np.pi, cand)
            cand = np.where(cand < lo, cand + 2 * np.pi, cand)
            if ((cand < lo) | (cand > hi)).any() or not bool(success(robot, torch.from_numpy(cand)[None], target[i : i + 1])[0]):
                continue
            best = min(best, distance(cand, q[i].numpy()))
        if best < math.inf:
            counted += 1
            mine = distance(near.theta[i].numpy(), q[i].numpy())
            nearest_ok += bool(near.converged[i]) and mine <= best + 1e-6
    return {
        "near_is_nearest": nearest_ok / max(counted, 1),
        "torchik_near_us": near_us,
        "recall": found / max(total, 1),
        "analytic_within_limits_mean": float(np.mean(analytic_counts)),
        "torchik_solutions_mean": valid.sum(dim=-1).double().mean().item(),
        "torchik_solve_all_us": all_us,
        "eaik_us": eaik_us,
        "torchik_solve_all_cpu_us": all_cpu,
        "eaik_cpu_us": eaik_cpu,
        "solve_all_over_eaik_cpu": all_cpu / eaik_cpu,
        "torchik_seeds_mean": torch.cat([p.seeds[:, 0] for p in parts]).double().mean().item(),
    }


def main() -> None:
    global ROUNDS
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=1000, help="poses per arm (default 1000)")
    parser.add_argument("--single", type=int, default=200, help="queries timed at batch 1 (default 200)")
    parser.add_argument("--arms", default=",".join([*ARMS, "unseen6r"]),
                        help=f"comma-separated subset of {','.join(ARMS)},unseen6r")
    parser.add_argument("--unseen", default="0,1", help="seeds of the unseen6r arms (default 0,1)")
    parser.add_argument("--parts", default=",".join(PARTS),
                        help=f"what to run, a comma-separated subset of {','.join(PARTS)} (default all)")
    parser.add_argument("--rounds", type=int, default=ROUNDS, help=f"solve_all and EAIK passes (default {ROUNDS})")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (default 1, like TRAC-IK)")
    parser.add_argument(
        "--parallel", type=int, default=2, help="threads of torchik's extra batch column (default 2; 0 or 1: skip)"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the fit; the poses use seed + 1")
    parser.add_argument("--settings", default="", help="IKSettings overrides for every solver, e.g. "
                        "twin_radius=0,all_seeds=4 (default: the defaults)")
    parser.add_argument("--out", default=str(ROOT / "results" / "bench_pose_ik.json"))
    args = parser.parse_args()
    for item in filter(None, args.settings.split(",")):
        key, _, value = item.partition("=")
        SETTINGS[key.strip()] = json.loads(value) if value.strip() not in ("True", "False") else value.strip() == "True"
    parts = set(args.parts.split(","))
    if parts - set(PARTS):
        parser.error(f"--parts: expected some of {','.join(PARTS)}, got {args.parts!r}")
    ROUNDS = args.rounds
    torch.set_num_threads(args.threads)
    results = {
        "n": args.n,
        "threads": args.threads,
        "threads_by_solver": {"torchik": args.threads, "tracik": 1, "pk": args.threads},
        "torchik_parallel_threads": args.parallel if _numba.ENV_ENABLED and args.parallel > 1 else None,
        "torchik_compiled_backend": _numba.ENV_ENABLED,
        "numba": None if _numba.numba is None else _numba.numba.__version__,
        "torch": torch.__version__,
        "date": time.strftime("%Y-%m-%d"),
        "settings": SETTINGS,
        "arms": {},
    }
    import tempfile

    folder = tempfile.TemporaryDirectory()
    arms = {}
    for name in args.arms.split(","):
        if name == "unseen6r":
            for seed in args.unseen.split(","):
                path = Path(folder.name) / f"unseen6r_{seed}.urdf"
                path.write_text(unseen_6r_urdf(int(seed)))
                arms[f"unseen6r_{seed}"] = path
        else:
            arms[name] = ARMS[name]
    for name, path in arms.items():
        robot = load_robot(path, end_link=END_LINKS.get(name))
        text = Path(path).read_text()
        theta = make_dataset(robot, sampling="joint", n=args.n, seed=args.seed + 1).theta
        target = robot.fk_pose(theta)
        entry = {}
        if "first_near" in parts:
            entry["first_near"] = first_near(robot, str(path), args.seed, END_LINKS.get(name))
        if "solve" in parts:
            row, solver = bench_torchik(robot, target, args.single, args.seed, args.parallel)
            entry.update(torchik=row, tracik=bench_tracik(robot, text, target),
                         pk=bench_pk(robot, text, target, args.single))
        elif "solve_all" in parts:
            solver = PoseIK(robot, seed=args.seed, **SETTINGS).fit()
        if "solve_all" in parts and name.split("_")[0] in EAIK_ARMS:
            entry["solve_all"] = eaik_recall(robot, text, solver, target)
        results["arms"][name] = entry
        print(f"{name}: done", flush=True)
    folder.cleanup()
    par = results["torchik_parallel_threads"]
    header = (
        f"{'arm':<8} {'success torchik / TRAC-IK / pk':>31} {'us b1 torchik / TRAC-IK / pk':>30} "
        f"{'us b' + str(args.n) + ' torchik / pk':>20} {'TRAC/torchik':>12} "
        f"{'(CPU time)':>10} {'b' + str(args.n) + ' ' + str(par) + ' thr':>10} {'torch backend: succ / b1 / b' + str(args.n) + ' / same':>36} "
        f"{'fit s':>6} {'solve_all recall / us / EAIK us':>32} {'near: nearest / us':>19}"
    )
    print(f"threads: torchik {args.threads}, TRAC-IK 1, pytorch-kinematics {args.threads}; compiled: {_numba.ENV_ENABLED}")
    print(header)
    print("-" * len(header))
    for name, e in results["arms"].items():
        if "torchik" not in e:
            continue
        t, tr, p = e["torchik"], e["tracik"], e["pk"]
        ratio = tr["us_per_solve"] / t["us_batch_n"]
        e["tracik_over_torchik_batch_n"] = ratio
        e["tracik_over_torchik_batch1"] = tr["us_per_solve"] / t["us_batch1_median"]
        # CPU time (process_time) of the same calls: less sensitive to other processes than wall time
        e["tracik_over_torchik_batch_n_cpu"] = tr["cpu_us_per_solve"] / t["cpu_us_batch_n"]
        a = e.get("solve_all")
        recall = f"{a['recall']:.1%} / {a['torchik_solve_all_us']:.0f} / {a['eaik_us']:.1f}" if a else "-"
        near_col = f"{a['near_is_nearest']:.1%} / {a['torchik_near_us']:.0f}" if a else "-"
        c = t.get("compiled", {})
        par_col = f"{c['us_batch_n_parallel']:.1f}" if "us_batch_n_parallel" in c else "-"
        tt = t["torch"]
        same = f"{tt['same_branch_as_compiled']:.1%}" if "same_branch_as_compiled" in tt else "-"
        print(
            f"{name:<8} {t['success']:>9.1%} / {tr['success']:6.1%} / {p['success']:6.1%} "
            f"{t['us_batch1_median']:>10.0f} / {tr['us_per_solve']:7.0f} / {p['us_batch1_median']:7.0f} "
            f"{t['us_batch_n']:>11.1f} / {p['us_batch_n']:6.1f} {ratio:>11.1f}x "
            f"{e['tracik_over_torchik_batch_n_cpu']:>9.1f}x {par_col:>10} "
            f"{tt['success']:>12.1%} / {tt['us_batch1_median']:5.0f} / {tt['us_batch_n']:5.1f} / {same:>6} "
            f"{t['fit_s']:>6.1f} {recall:>32} {near_col:>19}"
        )
    print(f"\n{'arm':<12} {'fit+1st near s (CPU)':>21} {'load+1st near s (CPU)':>22} {'recall':>7} "
          f"{'solve_all / EAIK us (CPU)':>26} {'ratio wall / CPU':>17} {'seeds':>6}")
    for name, e in results["arms"].items():
        f, a = e.get("first_near"), e.get("solve_all")
        near_col = f"{f['fit_and_first_near_s']:.1f} ({f['fit_and_first_near_cpu_s']:.1f})" if f else "-"
        load_col = f"{f['load_and_first_near_s']:.2f} ({f['load_and_first_near_cpu_s']:.2f})" if f else "-"
        rec = f"{a['recall']:.1%}" if a else "-"
        times = f"{a['torchik_solve_all_cpu_us']:.0f} / {a['eaik_cpu_us']:.1f}" if a else "-"
        ratio = f"{a['torchik_solve_all_us'] / a['eaik_us']:.1f}x / {a['solve_all_over_eaik_cpu']:.1f}x" if a else "-"
        seeds = f"{a['torchik_seeds_mean']:.1f}" if a else "-"
        print(f"{name:<12} {near_col:>21} {load_col:>22} {rec:>7} {times:>26} {ratio:>17} {seeds:>6}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
