"""Accuracy of PMatch weights versus the matching resolution (long side), in one run.

For each ``--sizes`` value the weights match the real pairs (Middlebury motorcycle, graf1 ->
graf3) and ``--pose-pairs`` rendered-scene pairs at that long side: precision within 1/3 px,
homography corner error, relative-pose AUC and seconds per pair. This is how the shipped
weights' default ``working_size`` is chosen.

    python -m pipelines.benchmark_working_size --sizes 256 320 384 480 640
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from .benchmark import pose_rows, rendered_pose_pairs, suite_real
from .methods import PMatchMethod


def sweep(weights: str | None, sizes: list[int], pose_pairs: int) -> list[dict]:
    """One row per size: motorcycle and graf numbers, rendered-scene pose AUC."""
    pairs = rendered_pose_pairs(pose_pairs)
    rows = []
    for size in sizes:
        method = PMatchMethod(weights, working_size=size)
        torch.manual_seed(0)
        row = {"working_size": size}
        for real in suite_real({method.name: method}, quick=True):
            prefix = "moto" if real["pair"] == "motorcycle" else "graf"
            row |= {f"{prefix}_{k}": real.get(k) for k in ("matches", "seconds")}
            row |= {f"{prefix}_{k}": round(real[k], 2) for k in ("@1px", "@3px") if k in real}
            if prefix == "graf":
                row["graf_corner_error_px"] = real.get("corner_error_px")
        pose = pose_rows({method.name: method}, pairs)[0]
        row |= {k: round(pose[k], 2) for k in ("auc@5", "auc@10", "auc@20")}
        row["pose_seconds_per_pair"] = pose["seconds_per_pair"]
        rows.append(row)
        print(json.dumps(row))
    return rows


def markdown(rows: list[dict], command: str) -> str:
    lines = [f"`{command}`", "",
             "| long side | motorcycle % <1 px | % <3 px | graf % <3 px | graf corner err px | "
             "pose AUC@5 | @10 | @20 | s/pair (pose) |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['working_size']} | {r.get('moto_@1px')} | {r.get('moto_@3px')} | "
                     f"{r.get('graf_@3px')} | {r.get('graf_corner_error_px')} | {r['auc@5']} | "
                     f"{r['auc@10']} | {r['auc@20']} | {r['pose_seconds_per_pair']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    import sys

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", help="shipped name or checkpoint (default: the default weights)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 320, 384, 480, 640])
    parser.add_argument("--pose-pairs", type=int, default=20)
    parser.add_argument("--output", type=Path, help="write the table (markdown) and rows (.json next to it)")
    args = parser.parse_args(argv)
    bad = [s for s in args.sizes if s <= 0 or s % 8]
    if bad:
        parser.error(f"sizes must be positive multiples of 8, got {bad}")
    rows = sweep(args.weights, args.sizes, args.pose_pairs)
    table = markdown(rows, "python -m pipelines.benchmark_working_size " + " ".join(argv or sys.argv[1:]))
    print(table)
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(table)
        args.output.with_suffix(".json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
