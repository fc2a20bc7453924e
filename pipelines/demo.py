"""The embedded demo: a synthetic campus session, replayed with simulated measurements, and its report.

Everything runs from the clone, with no dataset and no network:

1. ``synthesize``: a synthetic NCLT-layout root (ground truth, 100 Hz odometry with drift, rendered
   Cam5 frames, simulated regressor measurements) under ``OUT/synthetic``;
2. ``read``: the session read back through the NCLT reader, summarised as ``relocalize info`` does
   (``OUT/session_info.txt``);
3. ``replay``: odometry and measurements fused by the back end; the replay's outputs in ``OUT``
   (online, smoothed and odometry-only trajectories, estimates, the frames' measurements, metrics,
   config, ``replay.mcap``);
4. ``report``: ``OUT/report.md`` with its PNG figures.

    .venv/bin/python pipelines/demo.py --out out/demo [--seed 0] [--duration-s 480] [--model CKPT]

With ``--model CKPT`` (a checkpoint of ``relocalize train``, trained on other synthetic sessions of
the same seed) a ``predict`` step replaces the simulated measurements with the regressor's predictions
from the rendered frames.

Each step is a function of the demo's state; :data:`STEPS` is the chain, read top to bottom. Later
steps (training the small CNN in the demo itself or a shipped checkpoint, the kidnap example, a small
prior sweep) go into that list when they fit the demo's time budget and the library calls they need
exist; none is imitated here.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

from relocalize.cli.info import describe
from relocalize.errors import RelocalizeError
from relocalize.io.atomic import write_text_atomic
from relocalize.io.nclt import read_session
from relocalize.replay import ReplayConfig, ReplayResult, replay, write_outputs
from relocalize.report import write_report
from relocalize.synth.config import SynthConfig
from relocalize.synth.session import write_synthetic_root
from relocalize.types import Measurements, Session

logger = logging.getLogger("demo")


@dataclass(frozen=True)
class DemoConfig:
    """What the demo makes.

    Attributes:
        out_dir: where everything goes (the report, its figures, replay.mcap; the synthetic root in
            ``synthetic/`` below it).
        seed: world, route, odometry and measurement seed.
        date: the synthetic session's name (an NCLT date: it sets the season).
        duration_s: length of the synthetic drive (s).
        image_width_px, image_height_px: size of the rendered Cam5 frames (small: the measurements are
            simulated, the frames are only written and shown in the MCAP).
        strategy: the back end's outlier-handling preset (see relocalize.replay.ReplayConfig).
        model: a regressor checkpoint (``relocalize train``); when given, the measurements are its
            predictions from the rendered frames instead of the simulated ones.
    """

    out_dir: Path = Path("out/demo")
    seed: int = 0
    date: str = "2012-01-08"
    duration_s: float = 480.0
    image_width_px: int = 128
    image_height_px: int = 32
    strategy: str = "robust"
    model: Path | None = None

    def synth_config(self) -> SynthConfig:
        """The synthetic world's config: the defaults, with this demo's route length and image size."""
        base = SynthConfig()
        return replace(
            base,
            route=replace(base.route, duration_s=self.duration_s),
            camera=replace(base.camera, width_px=self.image_width_px, height_px=self.image_height_px),
            dates=(self.date,),
        )


@dataclass
class DemoState:
    """What the steps hand each other."""

    config: DemoConfig
    session: Session | None = None
    measurements: Measurements | None = None
    result: ReplayResult | None = None
    report: Path | None = None
    timing_s: dict[str, float] = field(default_factory=dict)

    @property
    def root(self) -> Path:
        """The synthetic NCLT-layout root."""
        return self.config.out_dir / "synthetic"


def synthesize(state: DemoState) -> None:
    """Write the synthetic session in the NCLT layout (with simulated measurements)."""
    c = state.config
    dates = write_synthetic_root(state.root, c.synth_config(), [c.date], seed=c.seed)
    logger.info("synthetic root %s: sessions %s", state.root, ", ".join(dates))


def read(state: DemoState) -> None:
    """Read the session back through the NCLT reader and write what ``relocalize info`` would print."""
    state.session = read_session(state.root, state.config.date)
    state.measurements = state.session.measurements
    summary = describe(state.session)
    write_text_atomic(state.config.out_dir / "session_info.txt", summary + "\n")
    logger.info("session read back:\n%s", summary)


def predict(state: DemoState) -> None:
    """The regressor's measurements from the session's rendered frames (replacing the simulated ones)."""
    from relocalize.regressor.predict import predict_session  # torch is loaded only for this step

    if state.session is None or state.config.model is None:
        raise RelocalizeError("the predict step needs the session (read step) and a --model checkpoint")
    state.measurements = predict_session(state.session, state.config.model)
    logger.info("predicted %d measurements with %s", len(state.measurements), state.config.model)


def fuse(state: DemoState) -> None:
    """Replay the session's odometry with the measurements; write the replay's outputs."""
    session, measurements = state.session, state.measurements
    if session is None or measurements is None:
        raise RelocalizeError("the replay step needs a session with measurements (run the read step first)")
    result = replay(session, measurements, ReplayConfig(strategy=state.config.strategy))
    write_outputs(result, state.config.out_dir)
    state.result = result


def report(state: DemoState) -> None:
    """Write report.md and its figures beside the replay's outputs."""
    c = state.config
    source = f"measurements predicted by {c.model.name}" if c.model else "simulated measurements"
    state.report = write_report(
        c.out_dir,
        title=f"relocalize demo: synthetic session {c.date} ({c.duration_s:g} s, seed {c.seed}, {source})",
    )


Step = Callable[[DemoState], None]

#: The demo, top to bottom (``predict`` joins after ``read`` when a model is given).
STEPS: tuple[tuple[str, Step], ...] = (
    ("synthesize", synthesize),
    ("read", read),
    ("replay", fuse),
    ("report", report),
)


def steps_for(config: DemoConfig) -> tuple[tuple[str, Step], ...]:
    """The chain this config runs."""
    if config.model is None:
        return STEPS
    return (*STEPS[:2], ("predict", predict), *STEPS[2:])


def run(config: DemoConfig, steps: Sequence[tuple[str, Step]] | None = None) -> DemoState:
    """Run ``steps`` (default :func:`steps_for` the config) in order; returns the final state."""
    config.out_dir.mkdir(parents=True, exist_ok=True)
    state = DemoState(config)
    steps = steps_for(config) if steps is None else steps
    for name, step in steps:
        t0 = time.perf_counter()
        step(state)
        state.timing_s[name] = time.perf_counter() - t0
        logger.info("step %s: %.1f s", name, state.timing_s[name])
    return state


def parse_args(argv: Sequence[str] | None) -> DemoConfig:
    """The command line → a DemoConfig."""
    d = DemoConfig()
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    p.add_argument("--out", type=Path, default=d.out_dir, help=f"output folder (default {d.out_dir})")
    p.add_argument("--seed", type=int, default=d.seed, help=f"seed (default {d.seed})")
    p.add_argument("--duration-s", type=float, default=d.duration_s, help="length of the synthetic drive (s)")
    p.add_argument("--strategy", default=d.strategy, help=f"back-end strategy preset (default {d.strategy})")
    p.add_argument("--model", type=Path, default=None, help="regressor checkpoint: predict the measurements")
    p.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    a = p.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING if a.quiet else logging.INFO, format="%(levelname)s %(name)s: %(message)s"
    )
    return replace(d, out_dir=a.out, seed=a.seed, duration_s=a.duration_s, strategy=a.strategy, model=a.model)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the demo and print the report's path."""
    config = parse_args(argv)
    t0 = time.perf_counter()
    try:
        state = run(config)
    except RelocalizeError as e:
        print(f"demo: error: {e}", file=sys.stderr)
        return 2
    logger.info("demo done in %.1f s", time.perf_counter() - t0)
    print(state.report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
