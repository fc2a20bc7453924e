"""The factor-graph back end (the only gtsam user): factors, online smoother, final smoothing, strategies.

Modules (imports point one way, down this list): ``smoother`` (:class:`Backend`, driving the rest) →
``recovery`` → ``measurement``, ``online``, ``session`` → ``strategies`` → ``kidnap`` → ``alignment``;
``factors`` and ``scalar`` below them all. docs/backend.md describes each.

Typical use, one measurement frame at a time::

    backend = Backend(resolve_backend("robust", BackendConfig()), prior)
    for each frame: backend.add_frame(utime, delta, delta_covariance, measurement, measurement_covariance)
    result = backend.result(backend.smooth())
"""

from relocalize.backend.smoother import Backend, BackendCounts, BackendResult, InitialPrior
from relocalize.backend.strategies import DEFAULT_STRATEGY, STRATEGIES, BackendConfig, resolve_backend

__all__ = [
    "DEFAULT_STRATEGY",
    "STRATEGIES",
    "Backend",
    "BackendConfig",
    "BackendCounts",
    "BackendResult",
    "InitialPrior",
    "resolve_backend",
]
