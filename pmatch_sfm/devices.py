"""The one place that picks the torch device when the user names none."""

from __future__ import annotations

import torch


def resolve_device(device: str | None) -> str:
    """``device`` as given, or ``"cuda"`` where a GPU is available and ``"cpu"`` otherwise.

    Args:
        device: a torch device string (``"cpu"``, ``"cuda:1"``, ...) or ``None``.

    Returns:
        The device to use.
    """
    return device or ("cuda" if torch.cuda.is_available() else "cpu")
