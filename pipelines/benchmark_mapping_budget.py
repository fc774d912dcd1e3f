"""Mapping budget sweep: mapping seconds and pose error of one database under several budgets.

Maps a verified COLMAP database (a reconstruction's ``database.db``) once per budget, each in
its own process (its peak memory is the budget's), and scores every model against the ground truth::

    python -m pipelines.benchmark_mapping_budget RUN/database.db IMAGES GROUND_TRUTH \\
        -o benchmark_results/mapping_budget --per-image 500 1000 2000 off

``off`` maps the whole database (no budget, no completion pass); ``--final-adjustment`` adds
the optional global bundle adjustment after the completion pass. Writes ``results.json`` and a
``README.md`` table into the output folder; each row is the budget, what the mapper saw, the
seconds, registered images, median rotation error and AUC.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path

from pipelines.benchmark_scale import run_command
from pmatch_sfm.sfm.evaluate import pose_errors
from pmatch_sfm.sfm.mapping import MappingConfig, read_budget_report, read_model, read_models, run_mapping
from pmatch_sfm.sfm.mapping_budget import MappingBudget


def measure(database: Path, images: Path, truth: Path, output: Path, budget_text: str,
            per_pair: int | None, final_adjustment: bool) -> dict:
    """One budget's row: map in a child process (its peak memory is the budget's), score the model."""
    command = [sys.executable, "-m", "pipelines.benchmark_mapping_budget", "--map-only", str(database), str(images),
               str(truth), "-o", str(output), "--per-image", budget_text]
    if per_pair is not None:
        command += ["--per-pair", str(per_pair)]
    if final_adjustment:
        command.append("--final-adjustment")
    status, seconds, peak = run_command(command, output.parent / f"{output.name}.log", timeout=None)
    models = read_models(output) if status == 0 else []
    report = read_budget_report(output) if models else None
    budget = parse_budget(budget_text, per_pair)
    errors = pose_errors(models[0], read_model(truth)).summary() if models else {}
    return {"budget": asdict(budget) if budget else None, "final_adjustment": final_adjustment,
            "seconds": round(seconds, 1), "peak_mib": round(peak),
            "models": len(models), "registered": models[0].num_reg_images() if models else 0,
            "points": models[0].num_points3D() if models else 0,
            "seen": asdict(report) if report else None, "errors": errors}


def markdown(rows: list[dict], command: str) -> str:
    """The results as a README table."""
    lines = ["# Mapping budget sweep", "", f"Command: `{command}`", "",
             "| per image | per pair | final adjustment | matches the mapper saw | max obs./image | mapping s "
             "| registered | points | median rot. err (deg) | AUC@5 | peak MiB |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        budget, seen, errors = row["budget"], row["seen"], row["errors"]
        per_image = budget["per_image"] if budget else "off"
        per_pair = (budget["per_pair"] or "-") if budget else "-"
        matches = f"{seen['picked_matches']} of {seen['matches']}" if seen else "all"
        obs = seen["max_observations_per_image"] if seen else "-"
        rot = f"{errors['median_rotation_error_deg']:.3f}" if errors.get("median_rotation_error_deg") is not None \
            else "-"
        auc = f"{errors['auc@5']:.1f}" if errors.get("auc@5") is not None else "-"
        adjusted = "yes" if row.get("final_adjustment") else "no"
        lines.append(f"| {per_image} | {per_pair} | {adjusted} | {matches} | {obs} | {row['seconds']} | "
                     f"{row['registered']} | {row['points']} | {rot} | {auc} | {row['peak_mib']} |")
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
    parser.add_argument("--per-image", nargs="+", default=["500", "1000", "2000", "off"],
                        help="budgets to try: observation counts per image, or off")
    parser.add_argument("--per-pair", type=int, default=None, help="a per-pair match cap for every budget")
    parser.add_argument("--final-adjustment", action="store_true",
                        help="a global bundle adjustment after the completion pass")
    parser.add_argument("--map-only", action="store_true",
                        help="map into OUTPUT with the one budget given and stop (the sweep's child process)")
    args = parser.parse_args()
    if args.map_only:
        budget = parse_budget(args.per_image[0], args.per_pair)
        run_mapping(args.database, args.images, args.output,
                    MappingConfig(budget=budget, final_adjustment=args.final_adjustment))
        return
    for path in (args.database, args.images, args.ground_truth):
        if not path.exists():
            sys.exit(f"{path} does not exist")
    args.output.mkdir(parents=True, exist_ok=True)
    results = args.output / "results.json"
    rows = json.loads(results.read_text()) if results.exists() else []
    for text in args.per_image:
        name = text + ("" if args.per_pair is None else f"-pair{args.per_pair}") + \
            ("-adjusted" if args.final_adjustment else "")
        row = measure(args.database, args.images, args.ground_truth, args.output / "models" / name, text,
                      args.per_pair, args.final_adjustment)
        print(json.dumps(row), flush=True)
        rows.append(row)
        results.write_text(json.dumps(rows, indent=2))
    (args.output / "README.md").write_text(markdown(rows, "python -m pipelines.benchmark_mapping_budget "
                                                          + " ".join(sys.argv[1:])))


if __name__ == "__main__":
    main()
