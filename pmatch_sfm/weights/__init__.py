"""Weights shipped inside the package, and resolution of weight names to files.

No weights are ever downloaded: a name resolves to a file in this folder, anything else must
be a path to a local checkpoint (ours, or an official release file the user downloaded).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

WEIGHTS_DIR = Path(__file__).resolve().parent


@dataclass(frozen=True)
class ShippedWeights:
    """One set of shipped weights and the inference settings it was chosen with.

    Attributes:
        file: the checkpoint, in this folder.
        working_size: long side (pixels) images are matched at by default.
        upsample_size: long side of the stride-1 refinement pass after matching (``None``:
            none); both are written into the checkpoint's config when it is shipped, and a test
            checks that the file holds them.
    """

    file: str
    working_size: int
    upsample_size: int | None


SHIPPED = {"small-v0.10": ShippedWeights("pmatch_small_v0_10.pth", working_size=512, upsample_size=768)}
"""The shipped weights by versioned name."""
DEFAULT = "small-v0.10"


def resolve_weights(name_or_path: str | Path | None = None) -> Path:
    """Path of shipped weights ``name_or_path`` (``None``: the default) or of a local file.

    Raises:
        FileNotFoundError: neither a shipped name nor an existing file, or the shipped file
            is absent from this installation.
    """
    if name_or_path is None:
        name_or_path = DEFAULT
    if str(name_or_path) in SHIPPED:
        path = WEIGHTS_DIR / SHIPPED[str(name_or_path)].file
        if not path.is_file():
            raise FileNotFoundError(
                f"the shipped weights {name_or_path!r} are not in this installation ({path}); "
                "pass the path of a checkpoint, or use PMatch.from_preset(...) for random weights"
            )
        return path
    path = Path(name_or_path)
    if not path.is_file():
        raise FileNotFoundError(
            f"{name_or_path!s} is neither shipped weights ({sorted(SHIPPED)}) nor an existing file"
        )
    return path
