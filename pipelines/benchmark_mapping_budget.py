"""Mapping sweep: mapping seconds and pose error of one database under several mapping settings.

Maps a verified COLMAP database (a reconstruction's ``database.db``) once per combination of
budget, reprojection filter and final adjustment, each in its own process (its peak memory is
the setting's), and scores every model against the ground truth::

    python -m pipelines.benchmark_mapping_budget RUN/database.db IMAGES GROUND_TRUTH \\
        -o benchmark_results/mapping_budget --per-image 500 1000 2000 off \\
        --max-reprojection-error 4 2 --final-adjustment on off --loss-scale 0.5 0.25

``off`` maps the whole database (no budget, no completion pass, so no final adjustment either);
``--loss-scale`` is the final adjustment's Cauchy scale.
Writes ``results.json`` and a ``README.md`` table into the output folder; each row is the
setting, what the mapper saw, the seconds, registered images, median rotation error and AUC.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from dataclasses import asdict
from pathlib import Path

from pipelines.benchmark_scale import run_command
from pmatch_sfm.sfm.evaluate import pose_errors
from pmatch_sfm.sfm.mapping import MappingConfig, read_budget_report, read_model, read_models, run_mapping
from pmatch_sfm.sfm.mapping_budget import MappingBudget
from pmatch_sfm.strict_json import json_text, write_json


def measure(database: Path, images: Path, truth: Path, output: Path, budget_text: str,
            per_pair: int | None, max_error: float, loss_scale: float | None) -> dict:
    """One setting's row: map in a child process (its peak memory is the setting's), score the model.

    ``loss_scale`` is the final adjustment's Cauchy scale, ``None`` for no final adjustment.
    """
    command = [sys.executable, "-m", "pipelines.benchmark_mapping_budget", "--map-only", str(database), str(images),
               str(truth), "-o", str(output), "--per-image", budget_text, "--max-reprojection-error", str(max_error)]
    command += ["--final-adjustment", "off"] if loss_scale is None else \
        ["--final-adjustment", "on", "--loss-scale", str(loss_scale)]
    if per_pair is not None:
        command += ["--per-pair", str(per_pair)]
    status, seconds, peak = run_command(command, output.parent / f"{output.name}.log", timeout=None)
    models = read_models(output) if status == 0 else []
    report = read_budget_report(output) if models else None
    budget = parse_budget(budget_text, per_pair)
    errors = pose_errors(models[0], read_model(truth)).summary() if models else {}
    return {"budget": asdict(budget) if budget else None, "max_reprojection_error": max_error,
            "final_adjustment": loss_scale is not None, "loss_scale": loss_scale,
            "seconds": round(seconds, 1), "peak_mib": round(peak),
            "models": len(models), "registered": models[0].num_reg_images() if models else 0,
            "points": models[0].num_points3D() if models else 0,
            "seen": asdict(report) if report else None, "errors": errors}


def markdown(rows: list[dict], command: str) -> str:
    """The results as a README table."""
    lines = ["# Mapping sweep", "", f"Command: `{command}`", "",
             "| per image | per pair | filter px | final adjustment | matches the mapper saw | max obs./image "
             "| mapping s | registered | points | median rot. err (deg) | AUC@5 | peak MiB |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        budget, seen, errors = row["budget"], row["seen"], row["errors"]
        per_image = budget["per_image"] if budget else "off"
        per_pair = (budget["per_pair"] or "-") if budget else "-"
        matches = f"{seen['picked_matches']} of {seen['matches']}" if seen else "all"
        obs = seen["max_observations_per_image"] if seen else "-"
        rot = f"{errors['median_rotation_error_deg']:.3f}" if errors.get("median_rotation_error_deg") is not None \
            else "-"
        auc = f"{errors['auc@5']:.1f}" if errors.get("auc@5") is not None else "-"
        adjusted = f"Cauchy {row['loss_scale']:g} px" if row.get("loss_scale") else \
            ("yes" if row.get("final_adjustment") else "no")  # earlier sweeps: plain least squares
        max_error = row.get("max_reprojection_error", 4.0)  # earlier sweeps ran with COLMAP's filter
        lines.append(f"| {per_image} | {per_pair} | {max_error:g} | {adjusted} | {matches} | {obs} | "
                     f"{row['seconds']} | {row['registered']} | {row['points']} | {rot} | {auc} | {row['peak_mib']} |")
    return "\n".join(lines) + "\n"


def parse_budget(text: str, per_pair: int | None) -> MappingBudget | None:
    """``off`` or an observation count per image."""
    return None if text == "off" else MappingBudget(per_image=int(text), per_pair=per_pair)


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("database", type=Path, help="a verified COLMAP database")
    parser.add_argument("images", type=Path, help="its image folder")
    parser.add_argument("ground_truth", type=Path, help="a COLMAP model of the true cameras")
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--per-image", nargs="+", default=[str(MappingBudget().per_image)],
                        help="budgets to try: observation counts per image, or off (default: the default budget)")
    parser.add_argument("--per-pair", type=int, default=None, help="a per-pair match cap for every budget")
    parser.add_argument("--max-reprojection-error", nargs="+", type=float,
                        default=[MappingConfig().max_reprojection_error], help="reprojection filters to try, px")
    parser.add_argument("--final-adjustment", nargs="+", choices=("on", "off"), default=["on"],
                        help="with and/or without the robust bundle adjustment after the completion pass")
    parser.add_argument("--loss-scale", nargs="+", type=float, default=[MappingConfig().final_adjustment_loss_scale],
                        help="Cauchy scales of the final adjustment to try, px")
    parser.add_argument("--map-only", action="store_true",
                        help="map into OUTPUT with the one budget given and stop (the sweep's child process)")
    args = parser.parse_args()
    if args.map_only:
        budget = parse_budget(args.per_image[0], args.per_pair)
        run_mapping(args.database, args.images, args.output,
                    MappingConfig(budget=budget, max_reprojection_error=args.max_reprojection_error[0],
                                  final_adjustment=args.final_adjustment[0] == "on",
                                  final_adjustment_loss_scale=args.loss_scale[0]))
        return
    for path in (args.database, args.images, args.ground_truth):
        if not path.exists():
            sys.exit(f"{path} does not exist")
    args.output.mkdir(parents=True, exist_ok=True)
    results = args.output / "results.json"
    rows = json.loads(results.read_text()) if results.exists() else []
    # Without a budget there is no final adjustment: "off" budgets run once per filter.
    settings = dict.fromkeys(
        (text, max_error, scale if adjusted == "on" and text != "off" else None) for text, max_error, adjusted, scale
        in itertools.product(args.per_image, args.max_reprojection_error, args.final_adjustment, args.loss_scale))
    for text, max_error, scale in settings:
        name = text + ("" if args.per_pair is None else f"-pair{args.per_pair}") + f"-filter{max_error:g}" + \
            ("" if scale is None else f"-cauchy{scale:g}")
        row = measure(args.database, args.images, args.ground_truth, args.output / "models" / name, text,
                      args.per_pair, max_error, scale)
        print(json_text(row), flush=True)
        rows.append(row)
        write_json(results, rows)
    (args.output / "README.md").write_text(markdown(rows, "python -m pipelines.benchmark_mapping_budget "
                                                          + " ".join(sys.argv[1:])))


if __name__ == "__main__":
    main()
