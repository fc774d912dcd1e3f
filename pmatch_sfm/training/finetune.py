"""Finetuning PMatch with the paper's losses on synthetic pairs, resumable, with validation.

A run lives in one folder::

    last.pth     model, optimizer and step: resumed automatically
    best.pth     the best model so far by validation PCK, in pmatch-sfm's checkpoint format
    log.jsonl    one JSON object per logged step (losses, learning rate, speed) or validation

The batch of step ``k`` is generated from seed ``(seed, k)``, so a resumed run sees exactly the
data an uninterrupted one would have.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from ..model.checkpoint import read_checkpoint
from ..model.pmatch import SCALES, DenseDirection, PMatch
from .homography_pairs import HomographyConfig, sample_pair
from .losses import (
    LossWeights,
    certainty_loss,
    global_matching_loss,
    homography_loss,
    refinement_loss,
    refinement_masks,
    total_loss,
)
from .photometric import PhotometricConfig, augment
from .photos import load_photos, photo_files
from .planar_scenes import sample_scene_pair
from .supervision import DenseTruth, at_resolution, coarse_match_targets

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class FinetuneConfig:
    """Everything a finetuning run depends on (stored in its checkpoints).

    Attributes:
        preset: architecture of a fresh model (ignored when resuming or initialising).
        steps: total optimisation steps of the run.
        batch_size: pairs per step.
        lr, warmup_steps: Adam learning rate, linearly warmed up; it decays linearly to 10% over
            the last ``decay_fraction`` of the run.
        grad_clip: maximum gradient norm.
        refine_radius: DKM's rule: at scale s only pixels whose previous-scale error is below this
            (normalised units) are supervised by the refinement loss.
        checkpoint_every, log_every, validate_every: in steps.
        val_pairs: number of fixed validation pairs (from the ``val`` photos).
        workers: data-loading processes (0: in the training process).
    """

    preset: str = "small"
    steps: int = 100_000
    batch_size: int = 4
    lr: float = 2e-4
    warmup_steps: int = 500
    decay_fraction: float = 0.2
    grad_clip: float = 1.0
    seed: int = 0
    scene_fraction: float = 0.5
    homography: HomographyConfig = field(default_factory=HomographyConfig)
    photometric: PhotometricConfig = field(default_factory=PhotometricConfig)
    losses: LossWeights = field(default_factory=LossWeights)
    refine_radius: tuple[tuple[int, float], ...] = ((4, 0.125), (2, 0.03125), (1, 0.015625))
    checkpoint_every: int = 200
    log_every: int = 20
    validate_every: int = 1000
    val_pairs: int = 24
    workers: int = 0


class SyntheticPairs(Dataset):
    """Homography pairs and rendered-scene pairs mixed by ``scene_fraction``.

    Pair ``i`` is drawn from seed ``(seed, i)``: any index, any order, same pair.
    """

    def __init__(self, split: str, config: FinetuneConfig, photometric: bool = True) -> None:
        self.photos = load_photos(photo_files(split))
        self.textures = load_photos(photo_files(split), max_side=640)
        self.config = config
        self.photometric = config.photometric if photometric else None

    def __len__(self) -> int:
        return 2**62

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.config.seed, index])
        if rng.random() < self.config.scene_fraction:
            pair = sample_scene_pair(self.textures, rng, self.config.homography.image_size)
            if self.photometric is not None:
                for key in ("image0", "image1"):
                    view = (pair[key].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
                    pair[key] = torch.from_numpy(augment(view, rng, self.photometric)).permute(2, 0, 1).float() / 255
            return pair
        photo = self.photos[int(rng.integers(len(self.photos)))]
        return sample_pair(photo, rng, self.config.homography, self.photometric)


def _truths(batch: dict[str, torch.Tensor], side: str, size_hw: tuple[int, int]) -> dict[int, DenseTruth]:
    other = "1" if side == "0" else "0"
    full = DenseTruth(batch[f"warp{side}to{other}"], batch[f"valid{side}"], batch[f"plane{side}"])
    return {s: at_resolution(full, (size_hw[0] // s, size_hw[1] // s)) for s in SCALES}


def direction_losses(direction: DenseDirection, truths: dict[int, DenseTruth], config: FinetuneConfig,
                     generator: torch.Generator) -> dict[str, dict[int, torch.Tensor]]:
    """Refinement, certainty and homography losses of one direction at every scale."""
    warps = {s: direction.warps[s].permute(0, 2, 3, 1) for s in SCALES}
    masks = refinement_masks(warps, truths, dict(config.refine_radius))
    losses: dict[str, dict[int, torch.Tensor]] = {"refinement": {}, "certainty": {}, "homography": {}}
    for s in SCALES:
        truth = truths[s]
        losses["refinement"][s] = refinement_loss(warps[s], truth.warp, masks[s])
        losses["certainty"][s] = certainty_loss(direction.certainty_logits[s][:, 0], truth.valid)
        losses["homography"][s] = homography_loss(warps[s], truth.warp, truth.valid, truth.plane,
                                                  config.losses.homography_samples, generator)
    return losses


def compute_loss(model: PMatch, batch: dict[str, torch.Tensor], config: FinetuneConfig,
                 generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
    """The paper's total loss on a batch, averaged over both matching directions."""
    size_hw = tuple(batch["image0"].shape[-2:])
    out = model(batch["image0"], batch["image1"], symmetric=True)
    truths0, truths1 = _truths(batch, "0", size_hw), _truths(batch, "1", size_hw)
    coarse_hw = tuple(truths0[8].warp.shape[1:3])
    global_loss = 0.5 * (
        global_matching_loss(out.similarity, coarse_match_targets(truths0[8], coarse_hw))
        + global_matching_loss(out.similarity.transpose(1, 2), coarse_match_targets(truths1[8], coarse_hw)))
    totals, logs = [], {"global": float(global_loss.detach())}
    for name, direction, truths in (("0to1", out.forward, truths0), ("1to0", out.backward, truths1)):
        parts = direction_losses(direction, truths, config, generator)
        totals.append(total_loss(parts["refinement"], parts["certainty"], global_loss, parts["homography"],
                                 config.losses))
        if name == "0to1":
            for kind, values in parts.items():
                logs.update({f"{kind}_{s}": float(v.detach()) for s, v in values.items()})
    loss = 0.5 * (totals[0] + totals[1])
    logs["total"] = float(loss.detach())
    return loss, logs


@torch.no_grad()
def validate(model: PMatch, pairs: list[dict[str, torch.Tensor]]) -> dict[str, float]:
    """Dense PCK@1/3/5 px (at the training resolution) and mean end-point error, image 0 -> 1."""
    was_training = model.training
    model.eval()
    errors = []
    for pair in pairs:
        image0, image1 = pair["image0"][None].to(model.device), pair["image1"][None].to(model.device)
        warp = model(image0, image1).forward.warps[1][0].permute(1, 2, 0).cpu()
        h, w = warp.shape[:2]
        scale = torch.tensor([w / 2, h / 2])
        error = ((warp - pair["warp0to1"]) * scale).norm(dim=-1)
        errors.append(error[pair["valid0"]])
    model.train(was_training)
    error = torch.cat(errors)
    metrics = {f"pck@{t}": float((error <= t).float().mean() * 100) for t in (1, 3, 5)}
    metrics["epe"] = float(error.mean())
    return metrics


def learning_rate(step: int, config: FinetuneConfig) -> float:
    """Linear warm-up, constant, then linear decay to 10% over the last ``decay_fraction``."""
    if step < config.warmup_steps:
        return config.lr * (step + 1) / config.warmup_steps
    decay_start = config.steps * (1 - config.decay_fraction)
    if step < decay_start:
        return config.lr
    progress = (step - decay_start) / max(config.steps - decay_start, 1)
    return config.lr * (1 - 0.9 * min(progress, 1.0))


def _config_dict(config: FinetuneConfig) -> dict[str, Any]:
    return json.loads(json.dumps(dataclasses.asdict(config)))


def _check_resume(stored: dict[str, Any], config: FinetuneConfig) -> None:
    current = _config_dict(config)
    free = {"steps", "workers", "checkpoint_every", "log_every", "validate_every"}
    differing = sorted(k for k in set(stored) | set(current) if k not in free and stored.get(k) != current.get(k))
    if differing:
        raise ValueError(f"the run folder holds a run with different settings {differing}; use a new folder "
                         f"or the same settings (only {sorted(free)} may change)")


def finetune(run_dir: Path, config: FinetuneConfig, init: Path | None = None,
             device: str | None = None, max_minutes: float | None = None) -> Path:
    """Train (or resume) a finetuning run in ``run_dir``; returns the path of ``best.pth``.

    Args:
        init: weights to start from (a pmatch-sfm checkpoint), ignored when resuming.
        device: torch device; default CUDA when available.
        max_minutes: stop (after checkpointing) once this much wall time has passed.
    """
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    run_dir.mkdir(parents=True, exist_ok=True)
    last, best = run_dir / "last.pth", run_dir / "best.pth"
    state = read_checkpoint(last) if last.is_file() else None
    if state is not None:
        _check_resume(state["train_config"], config)
        model = PMatch.from_checkpoint_dict(state["model"], str(last))
        start, best_score = state["step"], state["best_score"]
    else:
        model = PMatch.from_checkpoint(init) if init else PMatch.from_preset(config.preset)
        start, best_score = 0, -math.inf
    model.to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    if state is not None:
        optimizer.load_state_dict(state["optimizer"])
    val_set = SyntheticPairs("val", dataclasses.replace(config, seed=config.seed + 1), photometric=False)
    val_pairs = [val_set[i] for i in range(config.val_pairs)]
    loader = DataLoader(SyntheticPairs("train", config), batch_size=config.batch_size,
                        sampler=range(start * config.batch_size, config.steps * config.batch_size),
                        num_workers=config.workers, persistent_workers=config.workers > 0)
    generator = torch.Generator(device=device)
    log = (run_dir / "log.jsonl").open("a")
    began, window = time.perf_counter(), time.perf_counter()

    def save(step: int) -> None:
        torch.save({"model": model.checkpoint_dict(), "optimizer": optimizer.state_dict(), "step": step,
                    "best_score": best_score, "train_config": _config_dict(config)}, last)

    step = start
    for step, batch in enumerate(loader, start=start):
        batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(step, config)
        generator.manual_seed(config.seed * 1_000_003 + step)
        loss, logs = compute_loss(model, batch, config, generator)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        done = step + 1
        if done % config.log_every == 0:
            seconds = (time.perf_counter() - window) / config.log_every
            window = time.perf_counter()
            log.write(json.dumps({"step": done, "lr": learning_rate(step, config), "grad_norm": float(grad_norm),
                                  "seconds_per_step": seconds, **logs}) + "\n")
            log.flush()
            logger.info("step %d loss %.4f (%.2f s/step)", done, logs["total"], seconds)
        if done % config.validate_every == 0 or done == config.steps:
            metrics = validate(model, val_pairs)
            score = 0.5 * (metrics["pck@1"] + metrics["pck@3"])
            log.write(json.dumps({"step": done, "validation": metrics}) + "\n")
            log.flush()
            logger.info("step %d validation %s", done, metrics)
            if score > best_score:
                best_score = score
                model.save_checkpoint(best, metadata={"step": done, "validation": metrics,
                                                      "train_config": _config_dict(config)})
        out_of_time = max_minutes is not None and time.perf_counter() - began > 60 * max_minutes
        if done % config.checkpoint_every == 0 or done == config.steps or out_of_time:
            save(done)
        if out_of_time:
            logger.info("stopping at step %d: %.0f minutes elapsed", done, max_minutes)
            break
    log.close()
    return best
