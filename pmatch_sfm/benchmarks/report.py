"""A run's results as markdown tables and as the files it writes: ``benchmark.json`` and ``benchmark.md``."""

from __future__ import annotations

import platform
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import torch

from .. import __version__
from ..configuration import to_dict
from ..strict_json import write_json
from .config import BenchmarkConfig

Results = dict[str, list[dict]]
"""Suite -> its rows, one per method (and pair or scene)."""


def rounded_mean(values: Sequence[float], digits: int = 3) -> float | None:
    """The mean of ``values`` rounded to ``digits``, ``None`` for none."""
    return round(float(np.mean(values)), digits) if len(values) else None


def markdown(results: Results) -> str:
    """One table per suite; nested values (per-stage seconds) are printed inline."""
    lines = []
    for suite, rows in results.items():
        if not rows:
            continue
        header = list(dict.fromkeys(key for row in rows for key in row))
        lines += [f"### {suite}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for row in rows:
            cells = []
            for key in header:
                value = row.get(key, "")
                if isinstance(value, float):
                    value = f"{value:.1f}" if abs(value) >= 10 else f"{value:.3g}"
                elif isinstance(value, dict):
                    value = ", ".join(f"{k} {v:.1f}" for k, v in value.items())
                cells.append(str(value))
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def environment() -> dict[str, str | int]:
    """The date, machine, torch threads and software versions of a run."""
    return {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "machine": platform.machine(),
            "processor": platform.processor() or platform.machine(), "torch_threads": torch.get_num_threads(),
            "python": platform.python_version(), "torch": torch.__version__, "pycolmap": pycolmap.__version__,
            "opencv": cv2.__version__, "pmatch_sfm": __version__}


def write_report(results: Results, config: BenchmarkConfig, output: Path) -> tuple[Path, Path]:
    """Write ``benchmark.json`` (environment, config, results) and ``benchmark.md`` into ``output``.

    Returns:
        Their paths.
    """
    output.mkdir(parents=True, exist_ok=True)
    env = environment()
    json_path, markdown_path = output / "benchmark.json", output / "benchmark.md"
    write_json(json_path, {"environment": env, "config": to_dict(config), "results": results}, default=str)
    versions = ", ".join(f"{k} {v}" for k, v in env.items() if k not in ("date", "machine", "processor"))
    markdown_path.write_text(f"Run {env['date']} on {env['processor']}, {config.threads} threads; versions: "
                             f"{versions}\n\n{markdown(results)}")
    return json_path, markdown_path
