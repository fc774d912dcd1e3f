"""The paper's Table 6 at our scale: what pMIM pretraining buys the finetuned matcher.

One pMIM run, then three finetuning runs with the same budget, data and seed that differ only in
their initialisation:

- ``random``: random initialisation;
- ``encoder``: pMIM encoder and transformers T, L (``transfer --encoder-only``);
- ``full``: pMIM encoder, transformers and the stride-8/4 refiners from R' (the paper's transfer).

Each arm reports the finetuning validation PCK@1/3/5 px over its run (the fixed held-out synthetic
split) and the relative-pose AUC of its final model on rendered scenes (the benchmark's pose
pairs). Every run resumes where it stopped; rerun the same command to continue.

    python -m scripts.experiments.pmim_ablation --out runs/table6 --pretrain-steps 1500 --finetune-steps 1000

writes ``table6.json``, ``table6.md`` and ``table6.png`` (validation curves) in ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import torch

from pipelines.figures import offscreen_pyplot, save_figure
from pipelines.plot_training import read_log
from pmatch_sfm.benchmarks.methods import PMatchMethod
from pmatch_sfm.benchmarks.pose import pose_rows, rendered_pose_pairs
from pmatch_sfm.model.checkpoint import read_checkpoint
from pmatch_sfm.model.pmatch import PMatch
from pmatch_sfm.strict_json import json_text, write_json
from pmatch_sfm.training.finetune import FinetuneConfig, finetune
from pmatch_sfm.training.loop import load_stage_config
from pmatch_sfm.training.pmim import PretrainConfig, load_pmim, pretrain, transfer_to_matcher

ARMS = {"random": "random initialisation", "encoder": "pMIM encoder + T, L",
        "full": "pMIM encoder + T, L + refiners (paper)"}


def scaled(config, steps: int, image_size: tuple[int, int], batch_size: int, evaluations: int):
    """``config`` shortened to ``steps`` at ``image_size``, validated ``evaluations`` times."""
    return dataclasses.replace(
        config, steps=steps, batch_size=batch_size, warmup_steps=min(config.warmup_steps, max(steps // 10, 1)),
        validate_every=max(steps // evaluations, 1), checkpoint_every=max(min(steps // 10, 100), 1), log_every=10,
        homography=dataclasses.replace(config.homography, image_size=image_size))


def final_model(run_dir: Path) -> PMatch:
    """The model of a finished run's ``last.pth`` (the end of the budget, not the best step)."""
    return PMatch.from_checkpoint_dict(read_checkpoint(run_dir / "last.pth")["model"], str(run_dir))


def initialisations(out: Path, pmim_run: Path) -> dict[str, Path | None]:
    """Matcher checkpoints of each arm (``None``: random), from the pMIM run's final state."""
    pmim = load_pmim(read_checkpoint(pmim_run / "last.pth")["model"])
    paths: dict[str, Path | None] = {"random": None}
    for arm, refiners in (("encoder", False), ("full", True)):
        path = out / f"init_{arm}.pth"
        if not path.is_file():
            torch.manual_seed(0)  # the parts the transfer leaves random start alike in both arms
            transfer_to_matcher(pmim, include_refiners=refiners).save_checkpoint(path, metadata={"pmim": str(pmim_run)})
        paths[arm] = path
    return paths


def validation_curve(run_dir: Path) -> list[dict]:
    """``[{"step", "pck@1", "pck@3", "pck@5", "epe"}]`` of a run's validations."""
    return [{"step": r["step"], **r["validation"]} for r in read_log(run_dir / "log.jsonl")[1]]


def plot(curves: dict[str, list[dict]], output: Path) -> None:
    plt = offscreen_pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8), sharex=True)
    for axis, key in zip(axes, ("pck@1", "pck@3", "pck@5"), strict=True):
        for arm, curve in curves.items():
            axis.plot([r["step"] for r in curve], [r[key] for r in curve], marker="o", label=ARMS[arm])
        axis.set(xlabel="finetuning step", ylabel="% of co-visible pixels", title=f"validation {key.upper()} px")
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    save_figure(fig, output)


def markdown(rows: list[dict], settings: dict) -> str:
    lines = [f"pMIM ablation (paper Table 6 shape), `{settings['command']}`", "",
             f"pMIM: {settings['pretrain_steps']} steps; finetuning: {settings['finetune_steps']} steps of "
             f"{settings['batch_size']} pairs at {settings['image_size'][0]}x{settings['image_size'][1]} per arm; "
             f"pose AUC on {settings['pose_pairs']} rendered 480x640 pairs matched at long side "
             f"{max(settings['image_size'])}.", "",
             "| initialisation | PCK@1 | PCK@3 | PCK@5 | EPE px | pose AUC@5 | @10 | @20 |",
             "|---|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {ARMS[row['arm']]} | {row['pck@1']:.2f} | {row['pck@3']:.2f} | {row['pck@5']:.2f} | "
                     f"{row['epe']:.1f} | {row['auc@5']:.1f} | {row['auc@10']:.1f} | {row['auc@20']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="folder of the four runs and the results")
    parser.add_argument("--pretrain-steps", type=int, default=1500)
    parser.add_argument("--finetune-steps", type=int, default=1000)
    parser.add_argument("--image-size", type=int, nargs=2, default=(128, 160), metavar=("H", "W"))
    parser.add_argument("--batch-size", type=int, default=4)
    parser.add_argument("--evaluations", type=int, default=5, help="validations per finetuning run")
    parser.add_argument("--pose-pairs", type=int, default=20)
    parser.add_argument("--device", help="torch device (default: CUDA when available)")
    args = parser.parse_args(argv)
    size = tuple(args.image_size)
    if args.pretrain_steps < 1 or args.finetune_steps < 1:
        parser.error("--pretrain-steps and --finetune-steps must be positive")

    pmim_run = args.out / "pretrain"
    pretrain(pmim_run, scaled(load_stage_config(PretrainConfig, "pretrain", "cpu-small"), args.pretrain_steps,
                              size, args.batch_size, args.evaluations), args.device)
    finetune_config = scaled(load_stage_config(FinetuneConfig, "finetune", "cpu-small"), args.finetune_steps, size,
                             args.batch_size, args.evaluations)
    pose_pairs = rendered_pose_pairs(args.pose_pairs)
    rows, curves = [], {}
    for arm, init in initialisations(args.out, pmim_run).items():
        run_dir = args.out / arm
        torch.manual_seed(0)  # the random arm's initialisation
        finetune(run_dir, finetune_config, init, args.device)
        curves[arm] = validation_curve(run_dir)
        # Matched at the long side it was trained at (as the shipped weights are).
        method = PMatchMethod(str(final_model(run_dir).save_checkpoint(run_dir / "final.pth")), working_size=max(size))
        pose = pose_rows({arm: method}, pose_pairs)[0]
        rows.append({"arm": arm, **curves[arm][-1], **{k: pose[k] for k in ("auc@5", "auc@10", "auc@20")}})
        print(json_text(rows[-1]))
    settings = {"command": "python -m scripts.experiments.pmim_ablation " + " ".join(argv or sys.argv[1:]),
                "pretrain_steps": args.pretrain_steps, "finetune_steps": args.finetune_steps,
                "batch_size": args.batch_size, "image_size": size, "pose_pairs": args.pose_pairs}
    write_json(args.out / "table6.json", {"settings": settings, "rows": rows, "curves": curves}, indent=1)
    (args.out / "table6.md").write_text(markdown(rows, settings))
    plot(curves, args.out / "table6.png")
    print(markdown(rows, settings))


if __name__ == "__main__":
    main()
