"""Figures of the pipelines and scripts: matplotlib without a display, and PNGs written in one call.

Needs matplotlib (``pip install -e ".[train]"``).
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def offscreen_pyplot() -> ModuleType:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Figure, output: Path) -> Path:
    """Lay out ``fig``, write it to ``output`` (PNG, folders made) and close it."""
    fig.tight_layout()
    output.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(output, dpi=110)
    offscreen_pyplot().close(fig)
    return output
