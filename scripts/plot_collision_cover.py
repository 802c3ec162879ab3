"""The figure of docs/guides/collision.md: the Panda's sphere cover over its collision meshes, a floor and two boxes.

Usage: ``python scripts/plot_collision_cover.py [--out docs/guides/img/collision_cover.png]``
"""

from __future__ import annotations

import argparse
import io
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "collision"
URDF = DATA / "example-robot-data/robots/panda_description/urdf/panda.urdf"
SRDF = DATA / "example-robot-data/robots/panda_description/srdf/panda.srdf"
THETA = [0.3, -0.4, 0.0, -2.0, 0.0, 1.8, 0.8]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "guides" / "img" / "collision_cover.png"))
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    from torchik._io import write_bytes
    from torchik.collision import CollisionModel, Scene
    from torchik.collision.plot import plot_cover
    from torchik.robots import load_robot

    robot = load_robot(URDF, end_link="panda_hand_tcp")
    model = CollisionModel.from_urdf(robot, URDF, package_dirs=[DATA], srdf=SRDF)
    box = torch.eye(4, dtype=torch.float64)
    box[:3, 3] = torch.tensor([0.55, 0.25, 0.2])
    scene = Scene().add_halfspace([0.0, 0.0, 1.0], -0.03).add_box([0.3, 0.3, 0.4], box)
    scene.add_box([0.2, 0.6, 0.1], torch.tensor([[0.8, -0.6, 0, -0.3], [0.6, 0.8, 0, -0.4], [0, 0, 1, 0.5],
                                                  [0, 0, 0, 1.0]], dtype=torch.float64))
    fig = plot_cover(model, torch.tensor(THETA, dtype=torch.float64), scene, urdf=URDF, package_dirs=[DATA])
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110, bbox_inches="tight")
    write_bytes(args.out, buffer.getvalue())
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
