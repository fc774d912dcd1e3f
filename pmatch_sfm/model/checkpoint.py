"""Checkpoint formats: pmatch-sfm's own (config + state + metadata) and the official release's.

Our format is a ``torch.save`` dictionary::

    {"format": "pmatch-sfm", "format_version": 1, "config": {...}, "state_dict": {...},
     "metadata": {...}}

The official release (``pmatch_mega.pth``, ``pmatch_scannet.pth``) is a flat state_dict whose
names differ from ours only by the prefixes in :data:`OFFICIAL_PREFIXES`. :func:`load_weights_file`
reads either into a :class:`WeightsFile` (config and state under our names); every load into a
model is strict: a mismatch raises :class:`CheckpointMismatchError` listing the differing keys.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from .config import DEFAULT_OFFICIAL_SETTINGS, PMatchConfig, config_from_dict, get_preset, with_official_settings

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


@dataclass(frozen=True)
class WeightsFile:
    """What a weights file holds, in this package's terms.

    Attributes:
        config: the network's configuration (for an official file: the ``official`` preset with
            the chosen inference settings).
        state_dict: the tensors under this package's names.
        metadata: our checkpoints' metadata (empty for official files).
        official: whether the file is one of the authors' releases.
        source: where it was read from, for error messages.
    """

    config: PMatchConfig
    state_dict: dict[str, torch.Tensor]
    metadata: dict[str, Any]
    official: bool
    source: str


def official_state(obj: Any) -> dict[str, torch.Tensor] | None:
    """The official state_dict in ``obj`` (flat, or wrapped as ``{"state_dict": ...}``), else ``None``."""
    if isinstance(obj, Mapping) and "state_dict" in obj and is_official_state_dict(obj["state_dict"]):
        obj = obj["state_dict"]
    return dict(obj) if is_official_state_dict(obj) else None


def parse_weights(obj: Any, source: str, official_settings: str | None = None) -> WeightsFile:
    """Interpret a loaded checkpoint object: one of ours, or an official release state_dict.

    Args:
        obj: what ``torch.load`` returned.
        source: where it came from, for error messages.
        official_settings: for an official state_dict, the name of its inference settings
            (:data:`config.OFFICIAL_SETTINGS`; default ``"megadepth"``); an error for our
            checkpoints, which carry their own.

    Raises:
        ValueError: neither format, a format version we cannot read, unknown settings, or
            settings given for one of our checkpoints.
    """
    state = official_state(obj)
    if state is not None:
        config = with_official_settings(get_preset("official"), official_settings or DEFAULT_OFFICIAL_SETTINGS)
        try:
            renamed = from_official_names(state)
        except KeyError as error:
            raise ValueError(f"{source}: {error.args[0]}") from None
        return WeightsFile(config, renamed, {}, True, source)
    checkpoint = validate_own_checkpoint(obj, source)
    if official_settings is not None:
        raise ValueError(f"{source} is a pmatch-sfm checkpoint, which carries its own inference settings; "
                         "official settings apply only to the authors' checkpoint files")
    return WeightsFile(config_from_dict(checkpoint["config"]), dict(checkpoint["state_dict"]),
                       dict(checkpoint.get("metadata", {})), False, source)


def load_weights_file(path: str | Path, official_settings: str | None = None) -> WeightsFile:
    """:func:`read_checkpoint` then :func:`parse_weights` of a file."""
    return parse_weights(read_checkpoint(path), str(path), official_settings)
