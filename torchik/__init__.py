"""torchik: learning robot inverse kinematics with local models in PyTorch."""

__version__ = "0.1.0"
