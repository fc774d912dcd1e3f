"""Finetuning PMatch with the paper's losses on synthetic pairs (homographies and rendered scenes).

Runs through :func:`pmatch_sfm.training.loop.train`: resumable, logged, validated by dense PCK.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from ..configuration import from_dict
from ..devices import resolve_device
from ..images import rgb_to_tensor
from ..model.checkpoint import read_checkpoint
from ..model.modes import evaluation_mode
from ..model.pmatch import SCALES, DenseDirection, PMatch
from ..synthetic.homography_pairs import HomographyConfig, sample_pair
from ..synthetic.photometric import PhotometricConfig, augment_pair
from ..synthetic.planar_scenes import ScenePairConfig, sample_scene_pair
from .datasets import open_dataset
from .freezing import freeze_all_but, frozen_parts_to_eval
from .loop import Schedule, train
from .losses import (
    LossWeights,
    certainty_loss,
    global_matching_loss,
    homography_loss,
    refinement_loss,
    refinement_masks,
    total_loss,
)
from .photos import load_photos, photo_files
from .supervision import DenseTruth, coarse_match_targets, truths_from_sample, with_scales


@dataclass(frozen=True)
class FinetuneConfig(Schedule):
    """Everything a finetuning run depends on (stored in its checkpoints); see also :class:`Schedule`.

    Attributes:
        preset: architecture of a fresh model (ignored when resuming or initialising).
        scene_fraction: share of rendered 3-D scene pairs among the synthetic ones (the rest are
            homography pairs); the image size of all pairs is ``homography.image_size``.
        scenes: which scenes those pairs come from and how their cameras differ.
        real_data: optional real dataset, a spec of :func:`datasets.open_dataset`
            (e.g. ``colmap:sparse/0:images``), mixed in with share ``real_fraction``.
        real_fraction: share of the real pairs among all pairs (with ``real_data``).
        refine_radius: DKM's rule: at scale s only pixels whose previous-scale error is below this
            (normalised units) are supervised by the refinement loss.
        trainable: submodules to train (:mod:`pmatch_sfm.training.freezing`), e.g.
            ``["refiners"]``; empty: the whole model.
        batchnorm_statistics: update the running statistics of the trained BatchNorm layers
            (PyTorch's training mode); false keeps every BatchNorm layer's statistics as
            initialised, so that only weights learn.
    """

    preset: str = "small"
    scene_fraction: float = 0.5
    scenes: ScenePairConfig = field(default_factory=ScenePairConfig)
    real_data: str = ""
    real_fraction: float = 0.5
    homography: HomographyConfig = field(default_factory=HomographyConfig)
    photometric: PhotometricConfig = field(default_factory=PhotometricConfig)
    losses: LossWeights = field(default_factory=LossWeights)
    refine_radius: tuple[tuple[int, float], ...] = ((4, 0.125), (2, 0.03125), (1, 0.015625))
    trainable: tuple[str, ...] = ()
    batchnorm_statistics: bool = True


class SyntheticPairs(Dataset):
    """Homography pairs and rendered-scene pairs from the photos of one split.

    Pair ``i`` is drawn from seed ``(seed, i)``: any index, any order, same pair.

    Args:
        split: photo split (:mod:`pmatch_sfm.training.photos`).
        homography: view distribution; its ``image_size`` is also the scenes' image size.
        photometric: per-view photometric change, or ``None`` for none.
        scene_fraction: share of rendered 3-D scene pairs.
        seed: the pairs' random seed.
        scenes: the rendered scenes' kinds and cameras (``None``: the default ones).
    """

    def __init__(self, split: str, homography: HomographyConfig, photometric: PhotometricConfig | None,
                 scene_fraction: float, seed: int, scenes: ScenePairConfig | None = None) -> None:
        files = photo_files(split)
        self.photos = load_photos(files)
        self.textures = load_photos(files, max_side=640)
        self.homography, self.photometric = homography, photometric
        self.scene_fraction, self.seed, self.scenes = scene_fraction, seed, scenes or ScenePairConfig()

    @classmethod
    def for_training(cls, config: FinetuneConfig | Any, split: str = "train") -> SyntheticPairs:
        """The pairs of a training config (photometric changes on) or its validation set (off)."""
        if split == "train":
            return cls(split, config.homography, config.photometric, config.scene_fraction, config.seed,
                       config.scenes)
        return cls(split, config.homography, None, config.scene_fraction, config.seed + 1)

    def __len__(self) -> int:
        return 2**62

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, index])
        if rng.random() < self.scene_fraction:
            pair = sample_scene_pair(self.textures, rng, self.homography.image_size, self.scenes)
            if self.photometric is not None:
                views = [(pair[key].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
                         for key in ("image0", "image1")]
                for key, view in zip(("image0", "image1"), augment_pair(views, rng, self.photometric), strict=True):
                    pair[key] = rgb_to_tensor(view)
            return pair
        photo = self.photos[int(rng.integers(len(self.photos)))]
        return sample_pair(photo, rng, self.homography, self.photometric)


def certainty_target(warp: torch.Tensor, truth: DenseTruth, weights: LossWeights, scale: int) -> torch.Tensor:
    """``(B, H, W)`` bool positives of the certainty loss at ``scale``.

    Co-visible pixels; at the finest scale with ``weights.certainty_max_error_px``, only those
    whose predicted match (``warp (B, H, W, 2)``, normalised, not differentiated) is within that
    many pixels of the truth.
    """
    if weights.certainty_max_error_px is None or scale != min(SCALES):
        return truth.valid
    h, w = warp.shape[1:3]
    error_px = ((warp.detach() - truth.warp) * warp.new_tensor([w / 2, h / 2])).norm(dim=-1)
    return truth.valid & (error_px <= weights.certainty_max_error_px)


def direction_losses(direction: DenseDirection, truths: dict[int, DenseTruth], config: FinetuneConfig,
                     generator: torch.Generator) -> dict[str, dict[int, torch.Tensor]]:
    """Refinement, certainty and homography losses of one direction at every scale."""
    warps = {s: direction.warps[s].permute(0, 2, 3, 1) for s in SCALES}
    masks = refinement_masks(warps, truths, dict(config.refine_radius))
    pixels_hw = tuple(truths[min(SCALES)].warp.shape[1:3]) if config.losses.refinement_in_pixels else None
    losses: dict[str, dict[int, torch.Tensor]] = {"refinement": {}, "certainty": {}, "homography": {}}
    for s in SCALES:
        truth = truths[s]
        losses["refinement"][s] = refinement_loss(warps[s], truth.warp, masks[s], pixels_hw)
        losses["certainty"][s] = certainty_loss(direction.certainty_logits[s][:, 0],
                                                certainty_target(warps[s], truth, config.losses, s), truth.known)
        losses["homography"][s] = homography_loss(warps[s], truth.warp, truth.valid, truth.plane,
                                                  config.losses.homography_samples, generator)
    return losses


def compute_loss(model: PMatch, batch: dict[str, torch.Tensor], config: FinetuneConfig,
                 generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
    """The paper's total loss on a batch, averaged over both matching directions."""
    size_hw = tuple(batch["image0"].shape[-2:])
    out = model(batch["image0"], batch["image1"], symmetric=True)
    truths0, truths1 = truths_from_sample(batch, "0", size_hw), truths_from_sample(batch, "1", size_hw)
    coarse_hw = tuple(truths0[8].warp.shape[1:3])
    global_loss = global_matching_loss(out.similarity, coarse_match_targets(truths0[8], coarse_hw),
                                       coarse_match_targets(truths1[8], coarse_hw))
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
    """Dense PCK@1/3/5 px (in pixels of the pairs' resolution) and mean end-point error, image 0 -> 1."""
    errors = []
    with evaluation_mode(model):
        for pair in pairs:
            image0, image1 = pair["image0"][None].to(model.device), pair["image1"][None].to(model.device)
            warp = model(image0, image1).forward.warps[1][0].permute(1, 2, 0).cpu()
            h, w = image1.shape[-2:]  # errors in support-image pixels
            scale = torch.tensor([w / 2, h / 2])
            error = ((warp - pair["warp0to1"]) * scale).norm(dim=-1)
            errors.append(error[pair["valid0"]])
    error = torch.cat(errors)
    if error.numel() == 0:
        raise ValueError("the validation pairs have no co-visible pixels: check the validation data")
    metrics = {f"pck@{t}": float((error <= t).float().mean() * 100) for t in (1, 3, 5)}
    metrics["epe"] = float(error.mean())
    return metrics


def validation_pairs(config: FinetuneConfig) -> list[dict[str, torch.Tensor]]:
    """The fixed validation pairs of a config.

    These are the first ``val_pairs`` synthetic pairs of the validation photos at the config's
    image size (the same pairs for every run with that data).
    """
    pairs = SyntheticPairs.for_training(config, "val")
    return [pairs[i] for i in range(config.val_pairs)]


class MixedPairs(Dataset):
    """Item ``i`` is a pair of ``real`` with probability ``real_fraction`` (seeded by ``i``), else ``synthetic[i]``.

    Items carry per-scale truth (:func:`supervision.with_scales`) so that sparse and dense ones batch.
    """

    def __init__(self, synthetic: Dataset, real: Dataset, real_fraction: float, seed: int) -> None:
        self.synthetic, self.real, self.real_fraction, self.seed = synthetic, real, real_fraction, seed

    def __len__(self) -> int:
        return 2**62

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, index, 1])
        if rng.random() < self.real_fraction:
            return with_scales(self.real[int(rng.integers(len(self.real)))])
        return with_scales(self.synthetic[index])


def training_pairs(config: Any, needs_truth: bool = True) -> Dataset:
    """The training pairs of a finetuning or pMIM config: synthetic, mixed with ``real_data`` if set.

    ``needs_truth`` (finetuning) refuses ``pairs:`` data, which has no ground truth.
    """
    synthetic = SyntheticPairs.for_training(config)
    if not config.real_data:
        return synthetic
    if needs_truth and config.real_data.startswith("pairs:"):
        raise ValueError("pairs: data has no ground truth and only serves pMIM pretraining; finetune on "
                         "megadepth:, scannet: or colmap: data")
    return MixedPairs(synthetic, open_dataset(config.real_data, config.homography.image_size), config.real_fraction,
                      config.seed)


def stored_finetune_config(path: Path) -> FinetuneConfig | None:
    """The finetuning config weights were trained with, or ``None`` where they record none.

    A trainer's ``last.pth`` stores it beside the model; ``best.pth`` and shipped weights keep it
    in their metadata (``train_config``).
    """
    checkpoint = read_checkpoint(path)
    stored = checkpoint.get("train_config") or checkpoint.get("metadata", {}).get("train_config")
    return None if stored is None else from_dict(FinetuneConfig, stored, f"the training config of {path}")


def load_matcher(path: Path) -> PMatch:
    """A model checkpoint, or the trained model inside a training run's ``last.pth``."""
    checkpoint = read_checkpoint(path)
    if "optimizer" in checkpoint and "model" in checkpoint:  # a trainer checkpoint
        checkpoint = checkpoint["model"]
    return PMatch.from_checkpoint_dict(checkpoint, str(path))


class FinetuneTask:
    """Finetuning as a :class:`pmatch_sfm.training.loop.Task`."""

    def __init__(self, config: FinetuneConfig, init: Path | None = None) -> None:
        self.config, self.init = config, init
        self.dataset = training_pairs(config)
        self.val_pairs = validation_pairs(config)
        self.photos = {split: sorted(p.name for p in photo_files(split)) for split in ("train", "val")}

    def build(self, state: dict[str, Any] | None) -> PMatch:
        """The model to train: resumed from ``state``, else from ``init`` or the preset's random weights."""
        if state is not None:
            model = PMatch.from_checkpoint_dict(state, "last.pth")
        else:
            model = load_matcher(self.init) if self.init else PMatch.from_preset(self.config.preset)
        freeze_all_but(model, self.config.trainable, self.config.batchnorm_statistics)
        return model

    def state(self, model: PMatch) -> dict[str, Any]:
        """The model's checkpoint dictionary, as stored in ``last.pth``."""
        return model.checkpoint_dict()

    def loss(self, model: PMatch, batch: dict[str, torch.Tensor], step: int,
             generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        """The paper's finetuning loss of one batch and its parts for the log."""
        frozen_parts_to_eval(getattr(model, "module", model), self.config.batchnorm_statistics)
        return compute_loss(model, batch, self.config, generator)

    def validate(self, model: PMatch) -> dict[str, float]:
        """Dense PCK@1/3/5 px and mean end-point error on the fixed validation pairs."""
        return validate(model, self.val_pairs)

    def score(self, metrics: dict[str, float]) -> float:
        """What ``best.pth`` maximises: the mean of PCK@1 and PCK@3."""
        return 0.5 * (metrics["pck@1"] + metrics["pck@3"])

    def save_best(self, model: PMatch, path: Path, metadata: dict[str, Any]) -> None:
        """Write ``best.pth`` with the loop's metadata and the photo names this run trained and validated on."""
        model.save_checkpoint(path, metadata={**metadata, "training_photos": self.photos["train"],
                                              "validation_photos": self.photos["val"]})


def validate_weights(weights: Sequence[str], config: str | None = None, image_size: tuple[int, int] | None = None,
                     device: str | None = None) -> Iterator[str]:
    """Dense PCK and end-point error of each of ``weights`` on finetuning validation pairs, as JSON lines.

    Every name and config is checked before the first validation.

    Args:
        weights: shipped weights names or checkpoint paths (a trainer's ``last.pth``: its trained weights).
        config: a finetuning preset or JSON file whose validation pairs to use (``None``: the
            config each checkpoint was trained with).
        image_size: ``(H, W)`` to validate at instead of the config's.
        device: a torch device (``None``: CUDA where available, else the CPU).

    Yields:
        One JSON object per weights: its name, the config, the image size and the metrics.

    Raises:
        ValueError: ``config`` is ``None`` and a checkpoint records no finetuning config.
    """
    from ..strict_json import json_text
    from ..weights import resolve_weights
    from .loop import load_stage_config

    given = load_stage_config(FinetuneConfig, "finetune", config) if config else None
    jobs = []
    for name in weights:
        path = resolve_weights(name)
        stored = given or stored_finetune_config(path)
        if stored is None:
            raise ValueError(f"{name} records no finetuning config: pass --config (e.g. cpu-small)")
        if image_size:
            stored = replace(stored, homography=replace(stored.homography, image_size=tuple(image_size)))
        jobs.append((name, path, stored))
    target = resolve_device(device)
    pairs: dict[FinetuneConfig, list] = {}
    for name, path, job_config in jobs:
        if job_config not in pairs:
            pairs[job_config] = validation_pairs(job_config)
        metrics = validate(load_matcher(path).to(target), pairs[job_config])
        yield json_text({"weights": name, "config": config or "stored",
                         "image_size": list(job_config.homography.image_size),
                         **{k: round(v, 2) for k, v in metrics.items()}})


def finetune(run_dir: Path, config: FinetuneConfig, init: Path | None = None,
             device: str | None = None, max_minutes: float | None = None) -> Path:
    """Train (or resume) a finetuning run in ``run_dir``; returns the path of ``best.pth``.

    Args:
        run_dir: the run folder (``last.pth``, ``best.pth``, ``log.jsonl``); resumed if it holds a run.
        config: the training settings (a preset or a JSON file, see ``training/presets/``).
        init: weights to start from (a pmatch-sfm checkpoint, e.g. from pMIM transfer); ignored
            when resuming.
        device: torch device; default CUDA when available.
        max_minutes: stop (after checkpointing) once this much wall time has passed.
    """
    return train(run_dir, config, FinetuneTask(config, init), resolve_device(device), max_minutes)
