"""The replay: a session's odometry and a set of measurements through the back end, with outputs.

``replay(session, measurements, config) -> ReplayResult`` and ``write_outputs(result, out_dir, outputs)``.
"""

from typing import TYPE_CHECKING, Any

from relocalize.replay.config import OUTPUTS, MeasurementConfig, PriorConfig, ReplayConfig

if TYPE_CHECKING:
    from relocalize.replay.loop import ReplayResult, condition_measurements, initial_prior, replay
    from relocalize.replay.outputs import write_outputs

# The loop and the writers (and with them the back end, gtsam) are imported on first use: the
# configuration alone (the command line's help, a sweep spec) does not load them.
_LAZY = {
    "ReplayResult": "relocalize.replay.loop",
    "condition_measurements": "relocalize.replay.loop",
    "initial_prior": "relocalize.replay.loop",
    "replay": "relocalize.replay.loop",
    "write_outputs": "relocalize.replay.outputs",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "OUTPUTS",
    "MeasurementConfig",
    "PriorConfig",
    "ReplayConfig",
    "ReplayResult",
    "condition_measurements",
    "initial_prior",
    "replay",
    "write_outputs",
]
