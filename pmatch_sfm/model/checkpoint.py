"""Checkpoint formats: pmatch-sfm's own (config + state + metadata) and the official release's.

Our format is a ``torch.save`` dictionary::

    {"format": "pmatch-sfm", "format_version": 1, "config": {...}, "state_dict": {...},
     "metadata": {...}}

The official release (``pmatch_mega.pth``, ``pmatch_scannet.pth``) is a flat state_dict whose
names differ from ours only by the prefixes in :data:`OFFICIAL_PREFIXES`. Every load is strict:
a mismatch raises :class:`CheckpointMismatchError` listing the differing keys.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

FORMAT_NAME = "pmatch-sfm"
FORMAT_VERSION = 1

# (our prefix, official prefix); longest first so that no prefix shadows another.
OFFICIAL_PREFIXES: tuple[tuple[str, str], ...] = (
    ("global_matcher.support_embedding.proj.", "decoder.gp.pos_conv."),
    ("global_matcher.decoder.", "decoder.embedding_decoder."),
    ("matching_transformer.", "loftr.loftr_coarse."),
    ("pmim_transformer.", "loftr.transformers."),
    ("refiners.", "decoder.conv_refiner."),
    ("encoder.", "loftr.backbone."),
)


class CheckpointMismatchError(RuntimeError):
    """A state_dict does not match the model: missing, unexpected or mis-shaped tensors."""


def _rename(name: str, table: tuple[tuple[str, str], ...]) -> str:
    for src, dst in table:
        if name.startswith(src):
            return dst + name[len(src):]
    raise KeyError(f"no official name for parameter {name!r}")


def to_official_names(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename a state_dict of ours to the official release's tensor names."""
    return {_rename(k, OFFICIAL_PREFIXES): v for k, v in state.items()}


def from_official_names(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Rename an official state_dict to our tensor names (unknown prefixes raise ``KeyError``)."""
    inverse = tuple((dst, src) for src, dst in OFFICIAL_PREFIXES)
    return {_rename(k, inverse): v for k, v in state.items()}


def is_official_state_dict(obj: Any) -> bool:
    """Whether ``obj`` looks like a flat official state_dict."""
    return isinstance(obj, Mapping) and "loftr.backbone.conv1.weight" in obj


def check_state_dict(expected: Mapping[str, torch.Tensor], given: Mapping[str, Any], source: str) -> None:
    """Raise :class:`CheckpointMismatchError` unless ``given`` has exactly ``expected``'s names and shapes."""
    missing = sorted(set(expected) - set(given))
    unexpected = sorted(set(given) - set(expected))
    shapes = sorted(
        f"{k}: checkpoint {tuple(given[k].shape)} vs model {tuple(expected[k].shape)}"
        for k in set(expected) & set(given)
        if tuple(given[k].shape) != tuple(expected[k].shape)
    )
    if missing or unexpected or shapes:
        def listing(title: str, items: list[str]) -> str:
            shown = "\n    ".join(items[:20]) + ("\n    ..." if len(items) > 20 else "")
            return f"\n  {title} ({len(items)}):\n    {shown}" if items else ""
        raise CheckpointMismatchError(
            f"{source} does not match the model"
            + listing("missing from the checkpoint", missing)
            + listing("unexpected in the checkpoint", unexpected)
            + listing("shape mismatches", shapes)
        )


def read_checkpoint(path: str | Path) -> Any:
    """``torch.load`` a checkpoint file on the CPU, with a clear error for a missing file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many types for corrupt files
        raise ValueError(f"could not read checkpoint {path}: {error}") from error


def make_checkpoint(config: dict[str, Any], state_dict: Mapping[str, torch.Tensor],
                    metadata: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The checkpoint dictionary of our format (``torch.save`` it to write a file)."""
    return {"format": FORMAT_NAME, "format_version": FORMAT_VERSION, "config": config,
            "state_dict": dict(state_dict), "metadata": dict(metadata or {})}


def validate_own_checkpoint(obj: Any, source: str) -> dict[str, Any]:
    """Check the envelope of one of our checkpoints and return it."""
    if not isinstance(obj, Mapping) or obj.get("format") != FORMAT_NAME:
        raise ValueError(f"{source} is neither a pmatch-sfm checkpoint nor an official PMatch state_dict")
    version = obj.get("format_version")
    if version != FORMAT_VERSION:
        raise ValueError(f"{source} has checkpoint format version {version}; this pmatch-sfm reads "
                         f"version {FORMAT_VERSION}")
    for key in ("config", "state_dict"):
        if key not in obj:
            raise ValueError(f"{source} lacks its {key!r} entry")
    return dict(obj)
