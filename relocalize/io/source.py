"""Open a log, whatever it is: an NCLT root folder, an MCAP file (project JSON or ROS 2 CDR) or a rosbag2 bag
(its folder, its metadata.yaml or a .db3 file; SQLite or MCAP storage)."""

from __future__ import annotations

from pathlib import Path

from relocalize.errors import ConfigError, InputFormatError, MissingInputError
from relocalize.io.mcap_read import read_mcap
from relocalize.io.mcap_scan import McapReadConfig
from relocalize.io.nclt import NcltReadConfig, read_session
from relocalize.io.rosbag2 import bag_folder, read_bag
from relocalize.types import Session


def source_kind(path: str | Path) -> str:
    """``"rosbag2"`` for a bag (its folder, metadata.yaml or .db3), ``"nclt"`` for another folder,
    ``"mcap"`` for a ``.mcap`` file.

    Raises:
        MissingInputError: the path does not exist.
        InputFormatError: it is a file of another kind.
    """
    p = Path(path)
    if not p.exists():
        raise MissingInputError(
            f"{p}: no such file or folder (expected an NCLT root folder, a .mcap file or a rosbag2 bag)"
        )
    if bag_folder(p) is not None:
        return "rosbag2"
    if p.is_dir():
        return "nclt"
    if p.suffix.lower() == ".mcap":
        return "mcap"
    raise InputFormatError(
        p,
        "expected an NCLT root folder or a .mcap file, or a rosbag2 bag (its folder, metadata.yaml or .db3)",
    )


def open_source(
    path: str | Path,
    session: str | None = None,
    *,
    config: NcltReadConfig = NcltReadConfig(),  # noqa: B008 - a frozen dataclass
    mcap_config: McapReadConfig | None = None,
    odometry_topic: str | None = None,
    measurement_topic: str | None = None,
    groundtruth_topic: str | None = None,
) -> Session:
    """Read the session a log holds.

    Args:
        path: an NCLT root folder (any downloader's layout), a ``.mcap`` file or a rosbag2 bag.
        session: the NCLT session date, when the folder holds several; not used for MCAP or bags.
        config: how an NCLT folder is read.
        mcap_config: how an MCAP file or a bag is read (None: its defaults).
        odometry_topic, measurement_topic, groundtruth_topic: MCAP / bag topics to use instead of the
            ones found automatically; not used for NCLT.

    Raises:
        MissingInputError / InputFormatError: from the readers, naming file and line or record.
        ConfigError: an option that does not apply to this kind of source.
    """
    kind = source_kind(path)
    if kind == "nclt":
        given = [
            n
            for n, v in (
                ("odometry_topic", odometry_topic),
                ("measurement_topic", measurement_topic),
                ("groundtruth_topic", groundtruth_topic),
            )
            if v is not None
        ]
        if given:
            raise ConfigError(
                f"{path}: {', '.join(given)} apply to MCAP files and rosbag2 bags, not to an NCLT folder"
            )
        return read_session(path, session, config=config)
    if session is not None:
        raise ConfigError(
            f"{path}: a session date applies to NCLT folders; an MCAP file or a bag holds one session"
        )
    reader = read_bag if kind == "rosbag2" else read_mcap
    return reader(
        path,
        odometry_topic=odometry_topic,
        measurement_topic=measurement_topic,
        groundtruth_topic=groundtruth_topic,
        config=mcap_config if mcap_config is not None else McapReadConfig(),
    )
