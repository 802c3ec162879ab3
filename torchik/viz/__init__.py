"""Seeing the arm: a browser viewer (viser) and static matplotlib figures.

* :class:`Viewer`: a web page on 127.0.0.1 showing the arm from its URDF, a draggable target solved live, every
  ``solve_all`` branch as a ghost arm, a path played back, the scene and the collision cover, a calibration's nominal
  and calibrated arms (``torchik view ROBOT``; needs the ``viz`` extra: ``pip install 'torchik[viz]'``).
* :func:`plot_arm`: a 3-D matplotlib figure of one configuration (link frames, shapes, cover, scene).
* :mod:`torchik.viz.geometry` and :mod:`torchik.viz.scene`: the arm's shapes and what the page receives, as pure
  functions (no viser, no matplotlib); :mod:`torchik.viz.serve` hands them to viser.

``import torchik.viz`` imports neither viser nor matplotlib; :class:`Viewer` imports viser when it starts.
"""

from torchik.viz.geometry import ArmGeometry, Part, chain_frames, read_arm
from torchik.viz.plot import plot_arm
from torchik.viz.viewer import Viewer

__all__ = ["ArmGeometry", "Part", "Viewer", "chain_frames", "plot_arm", "read_arm"]
