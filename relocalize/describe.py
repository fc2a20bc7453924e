"""What a session holds, stream by stream, as text (what ``relocalize info`` prints and the demo saves as
``session_info.txt``)."""

from __future__ import annotations

from collections import Counter

import numpy as np
from numpy.typing import NDArray

from relocalize.types import Session


def stream_line(utime: NDArray[np.int64], n_gaps: int = 3, unit: str = "rows") -> str:
    """Rows, mean rate, time span and the largest gaps of a stream of (N,) µs times."""
    n = int(utime.size)
    if n == 0:
        return f"0 {unit}"
    if n == 1:
        return f"1 {unit.rstrip('s')} at utime {int(utime[0])}"
    span_s = (int(utime[-1]) - int(utime[0])) / 1e6
    rate = (n - 1) / span_s if span_s > 0 else float("inf")
    gaps = np.sort(np.diff(utime))[::-1][:n_gaps] / 1e6
    return (
        f"{n} {unit}, {rate:.3g} Hz, utime {int(utime[0])} .. {int(utime[-1])} ({span_s:.3f} s), "
        f"largest gaps {', '.join(f'{g:.3f}' for g in gaps)} s"
    )


def coverage(gt_utime: NDArray[np.int64], start: int, end: int, max_gap_s: float) -> float:
    """Fraction of [start, end] (µs) covered by ground-truth intervals no longer than ``max_gap_s``."""
    if end <= start or gt_utime.size < 2:
        return 0.0
    lo = np.maximum(gt_utime[:-1], start)
    hi = np.minimum(gt_utime[1:], end)
    ok = (np.diff(gt_utime) <= max_gap_s * 1e6) & (hi > lo)
    return float(np.sum((hi - lo)[ok]) / (end - start))


def describe(session: Session, max_gt_gap_s: float = 1.0) -> str:
    """The text ``relocalize info`` prints for ``session``."""
    out = [f"session {session.name}", f"world frame: {session.world_frame}", "odometry:"]
    for name, odo in session.odometry.items():
        out.append(f"  {name} ({odo.kind}): {stream_line(odo.utime)}")
        out.append(f"    covariance: {odo.covariance_source}")
    gt = session.groundtruth
    if gt is None:
        out.append("ground truth: none")
    else:
        out.append(f"ground truth: {stream_line(gt.utime)}")
        odo = session.primary_odometry()
        if len(odo) > 1:
            frac = coverage(gt.utime, int(odo.utime[0]), int(odo.utime[-1]), max_gt_gap_s)
            out.append(
                f"  coverage of {odo.name}'s span: {100 * frac:.1f}% (gaps > {max_gt_gap_s:g} s not covered)"
            )
    if session.groundtruth_node_utimes is not None:
        out.append(f"ground-truth nodes: {session.groundtruth_node_utimes.size}")
    if session.images:
        out.append("images:")
        for k, stream in sorted(session.images.items()):
            out.append(f"  camera {k}: {stream_line(stream.utime, unit='frames')}")
    else:
        out.append("images: none")
    m = session.measurements
    if m is None:
        out.append("measurements: none")
    else:
        po = int((~m.has_heading).sum())
        out.append(f"measurements: {stream_line(m.utime)}")
        out.append(f"  {po} position-only, {len(m) - po} full pose")
    ev = session.events
    if ev is None or len(ev) == 0:
        out.append("events: none")
    else:
        kinds = ", ".join(f"{k} {c}" for k, c in sorted(Counter(ev.kind).items()))
        out.append(f"events: {len(ev)} ({kinds})")
    if session.notes:
        out.append("notes:")
        out.extend(f"  - {note}" for note in session.notes)
    return "\n".join(out)
