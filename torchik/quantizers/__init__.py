"""Vector quantizers that place the local models' prototypes: batch K-means and the self-organizing map.

Both follow one protocol: ``start(x)`` (initial prototypes from the quantizer's generator), ``step(x) -> bool``
(one Lloyd iteration or one SOM epoch; True when converged or the schedule is over), ``distortion(x)`` (the
mean squared distance of ``x`` to the nearest prototype) and ``fit(x)`` (``start``, then ``step`` until True).
"""

from torchik.quantizers.kmeans import KMeans
from torchik.quantizers.som import SOM, SOMSchedule

__all__ = ["KMeans", "SOM", "SOMSchedule"]
