"""The one place that checks the torch device the user names, or picks one when none is named."""

from __future__ import annotations

import torch

DEVICE_TYPES = ("cpu", "cuda", "mps")
"""The kinds of torch device PMatch runs on."""


def _check_cuda(device: str, index: int | None) -> None:
    """Raise ``ValueError`` unless CUDA is available and has a device ``index``."""
    if not torch.cuda.is_available():
        reason = f"torch {torch.__version__} is built without CUDA" if torch.version.cuda is None else "no GPU found"
        raise ValueError(f"--device {device}: CUDA is not available on this machine ({reason}); use --device cpu")
    count = torch.cuda.device_count()
    if index is not None and index >= count:
        raise ValueError(f"--device {device}: this machine has {count} CUDA device(s), "
                         f"cuda:0 to cuda:{count - 1}; use one of those")


def resolve_device(device: str | None) -> str:
    """``device`` checked, or ``"cuda"`` where a GPU is available and ``"cpu"`` otherwise.

    Args:
        device: ``"cpu"``, ``"cuda"``, ``"cuda:N"``, ``"mps"`` or ``None``.

    Returns:
        The device to use.

    Raises:
        ValueError: an unknown device string, or a device this machine does not have; the
            message says what to use instead.
    """
    if device is None:
        return "cuda" if torch.cuda.is_available() else "cpu"
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError):
        parsed = None
    if parsed is None or parsed.type not in DEVICE_TYPES:
        raise ValueError(f"unknown device {device!r}; use cpu, cuda, cuda:N or mps")
    if parsed.type == "cuda":
        _check_cuda(device, parsed.index)
    elif parsed.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"--device {device}: MPS is not available on this machine; use --device cpu")
    return device
