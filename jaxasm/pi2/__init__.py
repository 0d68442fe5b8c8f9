"""PI², policy improvement with path integrals (thesis Sec. 4.3.3, Table 4.1).

In the style of an optax transformation: ``state = init(config, params)``; per update
``noisy, eps = sample(config, state, key)``, roll out ``noisy`` (batched) to get costs [K, T],
``state = update(config, state, eps, costs)``. ``run`` wraps that loop with a progress display.
"""

from jaxasm.pi2.algorithm import basis_vectors, init, sample, update, update_with_info
from jaxasm.pi2.config import PI2Config, PI2Info, PI2State
from jaxasm.pi2.loop import LearningCurve, run

__all__ = [
    "LearningCurve",
    "PI2Config",
    "PI2Info",
    "PI2State",
    "basis_vectors",
    "init",
    "run",
    "sample",
    "update",
    "update_with_info",
]
