"""Accuracy of PMatch weights versus the inference settings, in one run: the matching
resolution (long side), an optional stride-1 refinement pass at a larger size, the sampling's
forward-backward check, the propagation at depth edges, the photometric sub-pixel refinement and
the selection by patch correlation.

For each ``--sizes`` x ``--upsample-sizes`` x ``--max-cycle-errors`` x ``--propagation`` x
``--subpixel`` x ``--selection`` x ``--seeds`` setting the weights match the real pairs (Middlebury motorcycle,
graf1 -> graf3) and ``--pose-pairs`` rendered-scene pairs: precision within 1/3 px (on the
motorcycle also near and away from depth edges), homography corner error, relative-pose AUC, the
pose matches' Sampson distance to the true epipolar geometry and seconds per pair. This is how
the shipped weights' default ``working_size`` and ``upsample_size``, the sampling's default
``max_cycle_error``, the default :class:`pmatch_sfm.matching.propagation.PropagationConfig`,
:class:`pmatch_sfm.matching.subpixel.SubpixelConfig` and
:class:`pmatch_sfm.matching.selection.SelectionConfig` are chosen. Several sampling ``--seeds``
show how much of a difference in pose AUC the choice of the sampled matches alone makes.

    python -m pipelines.benchmark_working_size --sizes 256 320 384 480 640
    python -m pipelines.benchmark_working_size --sizes 320 --max-cycle-errors off 4 2 1
    python -m pipelines.benchmark_working_size --sizes 384 --upsample-sizes none 512 640
    python -m pipelines.benchmark_working_size --sizes 512 --upsample-sizes 768 --subpixel off 3 5 5:0.7
    python -m pipelines.benchmark_working_size --sizes 512 --upsample-sizes 768 \
        --propagation off 4,8,12,16,24:0.05:-1 4,8,12,16,24:0.05:0.8 --seeds 0 1 2 --pose-pairs 40 \
        --all-homography-pairs
    python -m pipelines.benchmark_working_size --sizes 512 --upsample-sizes 768 --selection off 2:16 3:16 2:8 \
        --seeds 0 1 2 --pose-pairs 40 --all-homography-pairs
"""

from __future__ import annotations

import argparse
import functools
import itertools
from collections.abc import Sequence
from pathlib import Path

import torch

from pmatch_sfm.benchmarks.homography import suite_homography
from pmatch_sfm.benchmarks.methods import PMatchMethod
from pmatch_sfm.benchmarks.pose import pose_rows, rendered_pose_pairs
from pmatch_sfm.benchmarks.real import suite_real
from pmatch_sfm.configuration import OFF, parse_setting, setting_spelling
from pmatch_sfm.matching.propagation import PropagationConfig
from pmatch_sfm.matching.selection import SelectionConfig
from pmatch_sfm.matching.subpixel import SubpixelConfig
from pmatch_sfm.model.sampling import DEFAULT_MAX_CYCLE_ERROR
from pmatch_sfm.strict_json import json_text, write_json


def parse_max_cycle_error(text: str) -> float | None:
    """``--max-cycle-errors`` items: pixels, or ``off``."""
    return None if text == OFF else float(text)


def sweep(weights: str | None, sizes: list[int], cycle_errors: list[float | None], pose_pairs: int,
          upsample_sizes: Sequence[int] = (0,),
          subpixels: Sequence[SubpixelConfig | None] = (SubpixelConfig(),),
          propagations: Sequence[PropagationConfig | None] = (PropagationConfig(),),
          selections: Sequence[SelectionConfig | None] = (SelectionConfig(),),
          seeds: Sequence[int] = (0,), homography_pairs: bool = False) -> list[dict]:
    """One row per (size, upsample size, forward-backward threshold, propagation, sub-pixel
    refinement, selection, sampling seed): motorcycle and graf numbers, the homography suite's corner-error
    AUC (its 6 quick pairs, or all 30 with ``homography_pairs``), rendered-scene pose AUC.
    Upsample size 0 is no pass; sizes not above the working size are skipped."""
    pairs = rendered_pose_pairs(pose_pairs)
    rows = []
    for size, upsample, cycle, propagation, subpixel, selection, seed in itertools.product(
            sizes, upsample_sizes, cycle_errors, propagations, subpixels, selections, seeds):
        if upsample and upsample <= size:
            continue
        method = PMatchMethod(weights, working_size=size, max_cycle_error=cycle, upsample_size=upsample,
                              subpixel=subpixel, propagation=propagation, selection=selection, seed=seed)
        torch.manual_seed(0)
        row = {"working_size": size, "upsample_size": upsample, "max_cycle_error": cycle,
               "propagation": setting_spelling(propagation), "subpixel": setting_spelling(subpixel),
               "selection": setting_spelling(selection), "seed": seed}
        for real in suite_real({method.name: method}):
            prefix = "moto" if real["pair"] == "motorcycle" else "graf"
            row |= {f"{prefix}_{k}": real.get(k) for k in ("matches", "seconds")}
            row |= {f"{prefix}_{k}": round(real[k], 2)
                    for k in ("@1px", "@3px", "@3px_near_edges", "@3px_off_edges") if k in real}
            if prefix == "graf":
                row["graf_corner_error_px"] = real.get("corner_error_px")
        homography = suite_homography({method.name: method}, quick=not homography_pairs)[0]
        row |= {f"homography_{k}": round(homography[k], 2) for k in ("auc@3", "auc@5", "auc@10")}
        pose = pose_rows({method.name: method}, pairs)[0]
        row |= {k: round(pose[k], 2) for k in ("auc@5", "auc@10", "auc@20")}
        row |= {f"pose_{k}": pose[k] for k in ("sampson_@1px", "sampson_median_px")}
        row["pose_seconds_per_pair"] = pose["seconds_per_pair"]
        rows.append(row)
        print(json_text(row))
    return rows


def markdown(rows: list[dict], command: str) -> str:
    lines = [f"`{command}`", "",
             "| long side | upsample pass | max cycle error | propagation | sub-pixel | selection | seed | "
             "motorcycle % <1 px | "
             "% <3 px | near edges | off edges | graf % <1 px | % <3 px | graf corner err px | homography AUC@3 | "
             "@5 | @10 | pose AUC@5 | @10 | @20 | pose Sampson % <1 px | median px | s/pair (pose) |",
             "|---" * 23 + "|"]
    for r in rows:
        cycle = "off" if r["max_cycle_error"] is None else r["max_cycle_error"]
        upsample = r.get("upsample_size") or "-"
        lines.append(f"| {r['working_size']} | {upsample} | {cycle} | {r.get('propagation', 'off')} | "
                     f"{r.get('subpixel', 'off')} | {r.get('selection', 'off')} | {r.get('seed', 0)} | "
                     f"{r.get('moto_@1px')} | {r.get('moto_@3px')} | {r.get('moto_@3px_near_edges')} | "
                     f"{r.get('moto_@3px_off_edges')} | {r.get('graf_@1px')} | "
                     f"{r.get('graf_@3px')} | {r.get('graf_corner_error_px')} | {r['homography_auc@3']} | "
                     f"{r['homography_auc@5']} | {r['homography_auc@10']} | {r['auc@5']} | "
                     f"{r['auc@10']} | {r['auc@20']} | {r['pose_sampson_@1px']} | {r['pose_sampson_median_px']} | "
                     f"{r['pose_seconds_per_pair']} |")
    return "\n".join(lines) + "\n"


def _upsample_size(text: str) -> int:
    """``'none'`` -> 0 (no upsample pass), otherwise an integer long side."""
    return 0 if text.lower() == "none" else int(text)


def main(argv: list[str] | None = None) -> None:
    import sys

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", help="shipped name or checkpoint (default: the default weights)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 320, 384, 480, 640])
    parser.add_argument("--max-cycle-errors", nargs="+", type=parse_max_cycle_error, default=[DEFAULT_MAX_CYCLE_ERROR],
                        help="forward-backward thresholds of the sampling (matching-grid pixels), 'off' for none")
    parser.add_argument("--upsample-sizes", nargs="+", type=_upsample_size, default=[0],
                        help="long sides of a stride-1 refinement pass after matching, 'none' for none")
    parser.add_argument("--subpixel", nargs="+",
                        type=functools.partial(parse_setting, SubpixelConfig), default=[SubpixelConfig()],
                        help="sub-pixel refinements: RADIUS[:SIGMA[:DISCARD_BELOW]] or 'off'")
    parser.add_argument("--propagation", nargs="+",
                        type=functools.partial(parse_setting, PropagationConfig), default=[PropagationConfig()],
                        help="propagations at depth edges: DISTANCES[:MARGIN[:MIN_CORRELATION]] or 'off'")
    parser.add_argument("--selection", nargs="+",
                        type=functools.partial(parse_setting, SelectionConfig), default=[SelectionConfig()],
                        help="selections by patch correlation: OVERSAMPLE[:BINS] or 'off'")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="sampling seeds")
    parser.add_argument("--pose-pairs", type=int, default=20)
    parser.add_argument("--all-homography-pairs", action="store_true",
                        help="the homography suite's 30 pairs (default: its 6 quick ones)")
    parser.add_argument("--output", type=Path, help="write the table (markdown) and rows (.json next to it)")
    args = parser.parse_args(argv)
    bad = [s for s in args.sizes if s <= 0 or s % 8] + [s for s in args.upsample_sizes if s < 0 or s % 8]
    if bad:
        parser.error(f"sizes must be positive multiples of 8, got {bad}")
    rows = sweep(args.weights, args.sizes, args.max_cycle_errors, args.pose_pairs, args.upsample_sizes,
                 subpixels=args.subpixel, propagations=args.propagation, selections=args.selection,
                 seeds=args.seeds, homography_pairs=args.all_homography_pairs)
    table = markdown(rows, "python -m pipelines.benchmark_working_size " + " ".join(argv or sys.argv[1:]))
    print(table)
    if args.output:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(table)
        write_json(args.output.with_suffix(".json"), rows, indent=1)


if __name__ == "__main__":
    main()
