"""A fitted local model inside a torch module: gradients flow through it into the layers around it.

A planar 2R arm sees its targets through a camera whose pose relative to the arm's base is unknown. A fitted
RBF network (the study's inverse model, no trainable parameters, only buffers) maps base-frame positions to
joint angles; a linear layer in front of it learns the camera-to-base transform from the arm's own forward
kinematics alone: loss = |fk(ik(layer(target in camera))) - target in base|².

Run:  python examples/model_in_torch_module.py [--steps 300]
"""

from __future__ import annotations

import argparse
import math

import torch

from torchik.data import make_dataset, split
from torchik.models import RBFN
from torchik.robots import load_robot


class Reacher(torch.nn.Module):
    """Joint angles for targets given in the camera frame: a learned camera-to-base map, then the IK model."""

    def __init__(self, ik: torch.nn.Module):
        super().__init__()
        self.ik = ik.requires_grad_(False)                      # fitted: buffers only, nothing to train
        self.camera_to_base = torch.nn.Linear(2, 2, dtype=torch.float64)
        with torch.no_grad():                                   # start from "the camera is at the base"
            self.camera_to_base.weight.copy_(torch.eye(2, dtype=torch.float64))
            self.camera_to_base.bias.zero_()

    def forward(self, target_in_camera: torch.Tensor) -> torch.Tensor:
        return self.ik(self.camera_to_base(target_in_camera))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="Adam steps (default 300)")
    args = parser.parse_args(argv)

    robot = load_robot("planar2r")
    train, val, test = split(make_dataset(robot), seed=0)       # the study's data set: x [N, 2] m, theta [N, 2] rad
    ik = RBFN(100, ridge=1e-12, seed=0).fit(train.x, train.theta)  # a tiny ridge keeps wide units well posed

    # The unknown camera pose: rotated by 3 degrees and shifted by (4, -3) mm from the base.
    angle, shift = math.radians(3.0), torch.tensor([0.004, -0.003], dtype=torch.float64)
    rot = torch.tensor([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]], dtype=torch.float64)
    target_in_base = test.x
    target_in_camera = (target_in_base - shift) @ rot           # p_cam = Rᵀ (p_base - t), as row vectors

    reacher = Reacher(ik)
    optimizer = torch.optim.Adam(reacher.parameters(), lr=1e-3)

    def reach_error() -> torch.Tensor:
        return (robot.fk(reacher(target_in_camera)) - target_in_base).square().sum(-1).mean()

    before = reach_error().item()
    for _ in range(args.steps):
        optimizer.zero_grad()
        loss = reach_error()
        loss.backward()                                         # through FK, the RBF network and the layer
        optimizer.step()
    after = reach_error().item()

    learned_shift = reacher.camera_to_base.bias.detach()
    print(f"mean squared reach error: {before:.3e} m² before, {after:.3e} m² after {args.steps} steps")
    print(f"camera shift: true {shift.tolist()}, learned {[round(v, 4) for v in learned_shift.tolist()]} (m)")

    # The model itself is differentiable in its input: dθ/dx at one target, by autograd.
    jac = torch.func.jacrev(ik)(test.x[0])
    print(f"dθ/dx at {test.x[0].tolist()}: {jac.tolist()}")
    assert after < 0.5 * before, "training did not reduce the reach error"


if __name__ == "__main__":
    main()
