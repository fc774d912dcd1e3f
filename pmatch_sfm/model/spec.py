"""Which matcher runs, and where: the one model setting every command and entry point takes."""

from __future__ import annotations

from dataclasses import dataclass

from ..weights import DEFAULT as DEFAULT_WEIGHTS
from .config import OFFICIAL_SETTINGS
from .pmatch import PMatch, load_model


@dataclass(frozen=True)
class ModelSpec:
    """The weights, their inference settings and the device of a matcher.

    Attributes:
        weights: shipped weights name or checkpoint path (``None``: the shipped default).
        official_settings: inference settings of one of the authors' checkpoints given as
            weights (``None``: its default; see docs/official-checkpoints.md).
        device: torch device (``None``: CUDA where available, else the CPU).
    """

    weights: str | None = None
    official_settings: str | None = None
    device: str | None = None

    def __post_init__(self) -> None:
        if self.official_settings is not None and self.official_settings not in OFFICIAL_SETTINGS:
            raise ValueError(f"official settings {self.official_settings!r} are not one of "
                             f"{', '.join(sorted(OFFICIAL_SETTINGS))}")

    def load(self) -> PMatch:
        """The matcher ready to run, in eval mode on its device (see :func:`load_model`)."""
        return load_model(self.weights, self.device, self.official_settings)

    def identity(self) -> str:
        """The weights by versioned name (and official settings), by which cached results are keyed.

        The shipped default is named by its version, so a new default invalidates cached matches.
        """
        name = self.weights or DEFAULT_WEIGHTS
        return f"{name}@{self.official_settings}" if self.official_settings else name
