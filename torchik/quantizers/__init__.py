"""Vector quantizers that place the local models' prototypes: batch K-means and the self-organizing map."""

from torchik.quantizers.kmeans import KMeans
from torchik.quantizers.som import SOM

__all__ = ["KMeans", "SOM"]
