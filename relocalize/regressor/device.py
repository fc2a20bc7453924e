"""Device selection: ``auto`` → CUDA when available, else CPU."""

from __future__ import annotations

import torch

from relocalize.errors import ConfigError


def select_device(name: str = "auto") -> torch.device:
    """``auto``, ``cpu`` or ``cuda`` (``cuda:N`` too) → a torch device; ConfigError if CUDA is asked for
    and absent."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"device {name!r} requested but CUDA is not available; use cpu or auto")
        return torch.device(name)
    raise ConfigError(f"device must be auto, cpu or cuda, got {name!r}")


def set_threads(n: int | None) -> None:
    """Use ``n`` intra-op CPU threads (None: leave torch's default). Called by the CLI and pipelines only."""
    if n is not None:
        torch.set_num_threads(max(1, int(n)))


def use_amp(device: torch.device, enabled: bool) -> bool:
    """Mixed precision is used only on CUDA."""
    return enabled and device.type == "cuda"
