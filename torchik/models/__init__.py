"""The six local models of the reference study, as ``nn.Module`` s fitted in closed form.

* :class:`RBFN`: radial basis function network (K-means centres, normalized Gaussians, OLS output layer).
* :class:`LMN`: local model network (RBFN with one local affine map per centre).
* :class:`LLM`: local linear mapping over a Kohonen SOM (one affine map per unit, the winner's is used).
* :class:`KSOM`: local linear mapping over the K SOM winners (lazy least squares on K prototypes).
* :class:`LWR`: locally weighted regression (lazy, one weighted least-squares fit per query).
* :class:`CP`: counterpropagation (SOM on [x; theta], the winner's theta-part).

Two baselines share their contract: :class:`GP` (exact Gaussian-process regression, hyper-parameters from
the marginal likelihood through GPyTorch, imported only by ``GP.fit``) and :class:`MLP` (a SiLU perceptron
trained full batch with Adam).

All derive from :class:`LocalModel`: ``fit(x, theta) -> self``, ``forward(x)``, ``in_domain(x)``, and the
step-wise ``start`` / ``step`` pair. Importing this package imports neither Lightning nor matplotlib.

:mod:`torchik.models.metric` wraps any of them in a per-dimension input metric (``InputMetric``: standardized
inputs times one weight per coordinate, ARD) and chooses the weights on validation data (``select_input_scale``).
"""

from torchik.models.base import LocalModel
from torchik.models.cp import CP
from torchik.models.gp import GP
from torchik.models.ksom import KSOM
from torchik.models.llm import LLM
from torchik.models.lmn import LMN
from torchik.models.lwr import LWR
from torchik.models.mlp import MLP
from torchik.models.rbfn import RBFN

__all__ = ["LocalModel", "RBFN", "LMN", "LLM", "KSOM", "LWR", "CP", "GP", "MLP"]
