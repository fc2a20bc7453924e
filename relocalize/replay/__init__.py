"""The replay: a session's odometry and a set of measurements through the back end, with outputs.

``replay(session, measurements, config) -> ReplayResult`` and ``write_outputs(result, out_dir, outputs)``.
"""

from relocalize.replay.config import OUTPUTS, MeasurementConfig, PriorConfig, ReplayConfig
from relocalize.replay.loop import ReplayResult, condition_measurements, initial_prior, replay
from relocalize.replay.outputs import write_outputs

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
