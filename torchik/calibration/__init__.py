"""Calibration: identify the arm as it is from measured joint readings and end-effector poses.

:func:`calibrate` fits the corrections of every joint origin and zero offset (geometric identification, written
back as a corrected URDF) and, on top, a learned joint correction for what no URDF parameter expresses. The result
is a :class:`CalibratedRobot`, which every part of torchik takes in place of the nominal robot.

Modules: :mod:`~torchik.calibration.chain` (the corrected chain and its parameters),
:mod:`~torchik.calibration.identify` (the geometric identification by Levenberg-Marquardt),
:mod:`~torchik.calibration.residual` and :mod:`~torchik.calibration.residual_fit` (the learned joint correction and
its fit), :mod:`~torchik.calibration.fit` (``calibrate``, ``update``, :class:`CalibratedRobot`),
:mod:`~torchik.calibration.files` (the calibration file's format), :mod:`~torchik.calibration.io` (measurement
files) and :mod:`~torchik.calibration.report`.
"""

from torchik.calibration.fit import CalibratedRobot, calibrate, load_calibration, update
from torchik.calibration.io import read_measurements, write_measurements
from torchik.calibration.report import CalibrationReport
from torchik.calibration.residual import JointResidual

__all__ = [
    "CalibratedRobot", "CalibrationReport", "JointResidual", "calibrate", "load_calibration", "read_measurements",
    "update", "write_measurements",
]
