"""Which loss term trains each refiner? Gradient norms of the refinement and certainty terms.

    python -m scripts.experiments.loss_gradients --weights small-v0.10 --config cpu-small-512 --batches 2

Each refiner's parameters receive gradients from its own scale's refinement and certainty terms
only (the warp and certainty are detached between scales). For a few training batches of a
finetuning config, this prints the norm of each term's gradient on each refiner's parameters,
as the total loss weights them (``1/4 L_r`` and ``1/4 w_c L_c`` of the image-0 direction; the
rest of the network frozen, as ``--train-only refiners`` trains), once with the config's losses
and once with the refinement error in pixels (``losses.refinement_in_pixels``). Where the
certainty term's gradient is the larger, Adam moves that refiner mostly as the certainty loss
asks, and its displacement output hardly learns.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import torch

from pmatch_sfm.model.pmatch import SCALES
from pmatch_sfm.training import finetune as ft
from pmatch_sfm.training.freezing import freeze_all_but
from pmatch_sfm.training.loop import load_stage_config
from pmatch_sfm.training.supervision import truths_from_sample
from pmatch_sfm.weights import resolve_weights

FIRST_ITEM = 1_000_000
"""Dataset index of the first batch's first pair (beyond what short runs train on)."""


def gradient_norms(model: torch.nn.Module, loss: torch.Tensor) -> dict[int, float]:
    """Norm of ``loss``'s gradient on each refiner's parameters, by stride (0 where it has none)."""
    norms = {}
    for scale in SCALES:
        parameters = list(model.refiners[str(scale)].parameters())
        grads = torch.autograd.grad(loss, parameters, retain_graph=True, allow_unused=True)
        norms[scale] = sum(float((g ** 2).sum()) for g in grads if g is not None) ** 0.5
    return norms


def term_gradients(model: torch.nn.Module, batch: dict[str, torch.Tensor],
                   config: ft.FinetuneConfig) -> dict[str, dict[int, float]]:
    """Per-refiner gradient norms of the weighted refinement and certainty terms of one batch."""
    out = model(batch["image0"], batch["image1"], symmetric=False)
    truths = truths_from_sample(batch, "0", tuple(batch["image0"].shape[-2:]))
    parts = ft.direction_losses(out.forward, truths, config, torch.Generator().manual_seed(0))
    terms = {"refinement": sum(parts["refinement"].values()) / 4,
             "certainty": config.losses.certainty * sum(parts["certainty"].values()) / 4}
    return {name: gradient_norms(model, loss) for name, loss in terms.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--weights", default="small-v0.10", help="shipped weights name or checkpoint")
    parser.add_argument("--config", default="cpu-small-occlusion", help="finetuning preset or JSON file")
    parser.add_argument("--batches", type=int, default=2, help="batches to average over")
    args = parser.parse_args(argv)
    config = load_stage_config(ft.FinetuneConfig, "finetune", args.config)
    model = ft.load_matcher(resolve_weights(args.weights))
    freeze_all_but(model.train(), ["refiners"])  # gradients of the refiners only, as when training them alone
    pairs = ft.SyntheticPairs.for_training(config)
    batches = [torch.utils.data.default_collate([pairs[FIRST_ITEM + b * config.batch_size + i]
                                                 for i in range(config.batch_size)]) for b in range(args.batches)]
    print(f"{args.weights}, {args.config}, {config.homography.image_size[0]}x{config.homography.image_size[1]}, "
          f"{args.batches} batches of {config.batch_size}; mean gradient norm per refiner")
    print("| refinement error | term | " + " | ".join(f"stride {s}" for s in SCALES) + " |")
    print("|---|---|" + "---|" * len(SCALES))
    for in_pixels in (config.losses.refinement_in_pixels, not config.losses.refinement_in_pixels):
        losses = dataclasses.replace(config.losses, refinement_in_pixels=in_pixels)
        runs = [term_gradients(model, batch, dataclasses.replace(config, losses=losses)) for batch in batches]
        for term in ("refinement", "certainty"):
            means = [sum(run[term][s] for run in runs) / len(runs) for s in SCALES]
            unit = "pixels" if in_pixels else "normalised"
            print(f"| {unit} | {term} | " + " | ".join(f"{m:.2e}" for m in means) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
