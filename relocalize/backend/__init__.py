"""The factor-graph back end (the only gtsam user): factors, online smoother, final smoothing, strategies.

Modules (imports point one way, down this list): ``smoother`` (:class:`Backend`, driving the rest) →
``recovery`` → ``measurement``, ``online``, ``session`` → ``strategies`` → ``kidnap`` → ``alignment``;
``mixtures`` (multimodal measurements as switched compiled factors), ``factors`` and ``scalar`` below
them all; ``results`` (the prior, counts and result types) has no gtsam. docs/backend.md describes
each. Beside them, ``bias_state``: a whole-log fusion with an explicit Gauss–Markov measurement-bias
state (docs/trust.md), the exact model the truth-free trust fit approximates.

Typical use, one measurement frame at a time::

    backend = Backend(resolve_backend("robust", BackendConfig()), prior)
    for each frame: backend.add_frame(utime, delta, delta_covariance, measurement, measurement_covariance)
    result = backend.result(backend.smooth())
"""

from typing import TYPE_CHECKING, Any

from relocalize.backend.results import BackendCounts, BackendResult, InitialPrior
from relocalize.backend.strategies import DEFAULT_STRATEGY, STRATEGIES, BackendConfig, resolve_backend

if TYPE_CHECKING:
    from relocalize.backend.smoother import Backend

# The smoother (and with it gtsam) is imported on first use, so that reading the configuration and its
# presets (the command line's help, a sweep spec) does not load gtsam.
_SMOOTHER_NAMES = ("Backend",)


def __getattr__(name: str) -> Any:
    if name in _SMOOTHER_NAMES:
        from relocalize.backend import smoother

        return getattr(smoother, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
