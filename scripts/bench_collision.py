"""Collision checks: torchik's sphere covers against coal on the URDFs' own meshes (speed, soundness, tightness).

For the UR5 and the Panda of ``tests/data/collision`` (example-robot-data's meshes and SRDFs), with a floor 3 cm
below the base and two boxes, on random configurations within the limits:

* speed: ``CollisionModel.in_collision`` at batch 1000, one thread, against Pinocchio's ``computeCollisions``
  (coal's collision calls over the same meshes and pairs, in one C++ loop; stops at the first collision) and
  against a Python loop of ``coal.collide`` calls; the ratio is coal's time per configuration over torchik's;
* sound: no configuration that coal finds in collision is called free (Pinocchio places the meshes with its own
  kinematics, an independent check of the link frames too);
* tight: the share of the configurations that coal finds free with a 2 cm security margin that torchik calls free;
* collision-free IK: on the Panda with the floor and ten boxes (:data:`BOXES_10`), ``PoseIK(robot, collision=model)``
  ``.solve(T, scene=scene)`` at batch 1000 on one thread beside plain ``solve`` in the same run (fastest of
  :data:`PASSES` alternating passes), on targets made from configurations that coal finds free; the answers are
  checked with coal (reach the target and free), and the plain answers that coal finds in collision are counted.

Usage: ``python scripts/bench_collision.py [--configs 10000] [--ik-targets 1000] [--out benchmarks/bench_collision.json]``
(needs ``pip install coal pin``; Pinocchio is optional, the coal loop always runs).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "collision"
ROBOTS = {
    "ur5": ("example-robot-data/robots/ur_description/urdf/ur5_robot.urdf", "ur5_test.srdf", "tool0"),
    "panda": ("example-robot-data/robots/panda_description/urdf/panda.urdf",
              "example-robot-data/robots/panda_description/srdf/panda.srdf", "panda_hand_tcp"),
}
FLOOR = -0.03
BATCH = 1000


def _pose(rot, pos):
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rot, pos
    return t


BOXES = [
    (np.array([0.3, 0.3, 0.4]), _pose(np.eye(3), [0.5, 0.2, 0.2])),
    (np.array([0.2, 0.6, 0.1]), _pose(np.array([[0.8, -0.6, 0], [0.6, 0.8, 0], [0, 0, 1]]), [-0.3, -0.4, 0.5])),
]


BOXES_10 = [(np.array([0.12, 0.12, 0.12]), _pose(np.eye(3), p)) for p in (
    [0.45, 0.3, 0.3], [0.45, -0.3, 0.5], [-0.4, 0.35, 0.4], [-0.35, -0.35, 0.25], [0.0, 0.5, 0.7],
    [0.0, -0.5, 0.15], [0.6, 0.0, 0.8], [-0.6, 0.0, 0.6], [0.3, 0.45, 0.9], [-0.3, -0.45, 0.85])]
"""Ten 12 cm boxes around the Panda (the IK benchmark's scene, with the floor)."""
PASSES = 3
IK_ROBOT = "panda"


def _configs(robot, n, seed):
    lower, upper = robot.joint_limits.unbind(-1)
    gen = torch.Generator().manual_seed(seed)
    return lower + (upper - lower) * torch.rand(n, robot.dof, generator=gen, dtype=torch.float64)


class Pinocchio:
    """Pinocchio's geometry model of the URDF with the model's link pairs and the obstacles, checked by
    ``computeCollisions`` (stop at the first collision)."""

    def __init__(self, urdf, model, robot):
        import coal
        import pinocchio as pin

        self.pin = pin
        self.model, self.geom = pin.buildModelsFromUrdf(str(urdf), [str(DATA)],
                                                        geometry_types=pin.GeometryType.COLLISION)
        frames = self.model.frames
        link_of = {i: frames[g.parentFrame].name for i, g in enumerate(self.geom.geometryObjects)}
        objects = {}
        for i, link in link_of.items():
            objects.setdefault(link, []).append(i)
        floor = coal.Halfspace(np.array([0.0, 0.0, 1.0]), FLOOR)
        obstacles = [pin.GeometryObject("floor", 0, 0, pin.SE3.Identity(), floor)]
        obstacles += [pin.GeometryObject(f"box{k}", 0, 0, pin.SE3(p[:3, :3], p[:3, 3]), coal.Box(*s))
                      for k, (s, p) in enumerate(BOXES)]
        first = len(self.geom.geometryObjects)
        for o in obstacles:
            self.geom.addGeometryObject(o)
        for a, b in model.pairs_:
            for i in objects.get(a, []):
                for j in objects.get(b, []):
                    self.geom.addCollisionPair(pin.CollisionPair(i, j))
        for link in model.link_names_:
            for i in objects.get(link, []):
                for k in range(len(obstacles)):
                    self.geom.addCollisionPair(pin.CollisionPair(i, first + k))
        self.data = self.model.createData()
        self.geom_data = pin.GeometryData(self.geom)
        names = [self.model.names[j] for j in range(1, self.model.njoints)]
        self.index = [names.index(n) for n in robot.joint_names]

    def q(self, theta):
        q = np.zeros(self.model.nq)
        q[[self.model.joints[j + 1].idx_q for j in self.index]] = theta
        return q

    def set_margin(self, margin):
        for r in self.geom_data.collisionRequests:
            r.security_margin = margin

    def collide(self, thetas):
        return np.array([self.pin.computeCollisions(self.model, self.data, self.geom, self.geom_data, self.q(t), True)
                         for t in thetas])


def run(name, configs, seed):
    from tests.test_collision_coal import CoalWorld  # the tests' coal loop: one place for that reference

    from torchik.collision import CollisionModel, Scene
    from torchik.robots import load_robot

    urdf, srdf, end = ROBOTS[name]
    robot = load_robot(DATA / urdf, end_link=end)
    start = time.perf_counter()
    model = CollisionModel.from_urdf(robot, DATA / urdf, package_dirs=[DATA], srdf=DATA / srdf)
    fit_s = time.perf_counter() - start
    scene = Scene().add_halfspace([0.0, 0.0, 1.0], FLOOR)
    for size, pose in BOXES:
        scene.add_box(size, torch.as_tensor(pose))
    theta = _configs(robot, configs, seed)
    model.in_collision(theta[:10], scene)  # compile
    start = time.perf_counter()
    ours = torch.cat([model.in_collision(chunk, scene) for chunk in theta.split(BATCH)]).numpy()
    ours_us = (time.perf_counter() - start) / configs * 1e6
    row = {"robot": name, "configs": configs, "links": len(model.link_names_),
           "spheres": int(sum(len(s) for s in model.spheres_.values())), "pairs": len(model.pairs_),
           "fit_s": round(fit_s, 2), "inflation_max_m": max(model.inflation_.values()), "torchik_us": ours_us}
    try:
        ref = Pinocchio(DATA / urdf, model, robot)
    except ImportError:
        ref = None
    thetas = theta.numpy()
    if ref is not None:
        start = time.perf_counter()
        truth = ref.collide(thetas)
        row["pinocchio_us"] = (time.perf_counter() - start) / configs * 1e6
        ref.set_margin(0.02)
        free2 = ~ref.collide(thetas)
        row["speedup_vs_pinocchio"] = row["pinocchio_us"] / ours_us
    loop = CoalWorld(robot, model, DATA / urdf)
    few = theta[: min(configs, 1000)]
    start = time.perf_counter()
    loop_truth = loop.collide(few, 0.0)
    row["coal_loop_us"] = (time.perf_counter() - start) / len(few) * 1e6
    row["speedup_vs_coal_loop"] = row["coal_loop_us"] / ours_us
    if ref is None:
        truth, free2, ours_few = loop_truth, ~loop.collide(few, 0.02), ours[: len(few)]
    else:
        ours_few = ours
        row["coal_loop_agrees_with_pinocchio"] = bool((loop_truth == truth[: len(few)]).all())
    row["coal_collisions"] = int(truth.sum())
    row["missed"] = int((truth & ~ours_few).sum())
    row["free_2cm"] = int(free2.sum())
    row["free_2cm_called_free"] = float((~ours_few[free2]).mean()) if free2.any() else None
    return row


def ik_run(name, targets, seed):
    """Collision-free IK against plain ``solve`` on ``name`` with the floor and :data:`BOXES_10` (see the module)."""
    import coal

    from tests.test_collision_coal import CoalWorld
    from torchik.collision import CollisionModel, Scene
    from torchik.ik import PoseIK
    from torchik.robots import load_robot

    urdf, srdf, end = ROBOTS[name]
    robot = load_robot(DATA / urdf, end_link=end)
    model = CollisionModel.from_urdf(robot, DATA / urdf, package_dirs=[DATA], srdf=DATA / srdf)
    scene = Scene().add_halfspace([0.0, 0.0, 1.0], FLOOR)
    for size, pose in BOXES_10:
        scene.add_box(size, torch.as_tensor(pose))
    world = CoalWorld(robot, model, DATA / urdf)
    world.obstacles = [(coal.Halfspace(np.array([0.0, 0.0, 1.0]), FLOOR), np.eye(4))]
    world.obstacles += [(coal.Box(*size), pose) for size, pose in BOXES_10]
    theta = _configs(robot, 4 * (targets + 200), seed + 1)
    theta = theta[torch.from_numpy(~world.collide(theta, 0.0))][: targets + 200]
    warm, goal = robot.fk_pose(theta[:200]), robot.fk_pose(theta[200:])
    start = time.perf_counter()
    plain = PoseIK(robot, seed=0).fit()
    solver = PoseIK(robot, seed=0, collision=model).fit()
    solver._ensure_siblings()  # the sibling table (built on first use of solve_all / near / a scene)
    setup_s = time.perf_counter() - start
    plain.solve(warm)
    solver.solve(warm, scene=scene)
    best = {"plain": np.inf, "scene": np.inf}
    for _ in range(PASSES):
        for key, call in (("plain", lambda g: plain.solve(g)), ("scene", lambda g: solver.solve(g, scene=scene))):
            start = time.perf_counter()
            answers = [call(chunk) for chunk in goal.split(BATCH)]
            best[key] = min(best[key], (time.perf_counter() - start) / len(goal) * 1e6)
            if key == "plain":
                before = answers
            else:
                after = answers
    t_plain = torch.cat([a.theta for a in before])
    sol_theta = torch.cat([a.theta for a in after])
    reached = torch.cat([(a.pos_err <= solver.settings.tol) & (a.rot_err <= solver.settings.rot_tol) for a in after])
    coal_free = reached.numpy() & ~world.collide(sol_theta, 0.0)
    return {"robot": name, "boxes": len(BOXES_10), "targets": len(goal), "batch": BATCH, "setup_s": round(setup_s, 1),
            "plain_us": best["plain"], "collision_free_us": best["scene"],
            "coal_free_share": float(coal_free.mean()),
            "called_free_share": float(torch.cat([a.converged for a in after]).double().mean()),
            "plain_colliding": int(world.collide(t_plain, 0.0).sum()), "target_us": 300.0, "goal_us": 143.0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", type=int, default=10000)
    parser.add_argument("--ik-targets", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "bench_collision.json"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    sys.path.insert(0, str(ROOT))
    from torchik import _numba
    from torchik._io import write_json

    _numba.set_threads()
    rows = [run(name, args.configs, args.seed) for name in ROBOTS]
    print(f"{'robot':7} {'spheres':>7} {'torchik us':>10} {'pinocchio us':>12} {'x':>6} {'coal loop us':>12} {'x':>6} "
          f"{'coal hits':>9} {'missed':>6} {'2cm free':>8} {'called free':>11}")
    for r in rows:
        print(f"{r['robot']:7} {r['spheres']:7d} {r['torchik_us']:10.2f} {r.get('pinocchio_us', float('nan')):12.2f} "
              f"{r.get('speedup_vs_pinocchio', float('nan')):6.1f} {r['coal_loop_us']:12.2f} "
              f"{r['speedup_vs_coal_loop']:6.1f} {r['coal_collisions']:9d} {r['missed']:6d} {r['free_2cm']:8d} "
              f"{r['free_2cm_called_free']:11.4f}")
    ik = ik_run(IK_ROBOT, args.ik_targets, args.seed)
    print(f"\ncollision-free IK, {ik['robot']}, floor + {ik['boxes']} boxes, batch {BATCH}, one thread, "
          f"{ik['targets']} targets from coal-free configurations:")
    print(f"{'plain us':>9} {'scene us':>9} {'coal-free':>9} {'called free':>11} {'plain colliding':>15}")
    print(f"{ik['plain_us']:9.1f} {ik['collision_free_us']:9.1f} {ik['coal_free_share']:9.4f} "
          f"{ik['called_free_share']:11.4f} {ik['plain_colliding']:>10d}/{ik['targets']}")
    write_json(args.out, {"torch": torch.__version__, "threads": 1, "batch": BATCH, "floor": FLOOR,
                          "target_speedup": 20.0, "rows": rows, "ik": ik})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
