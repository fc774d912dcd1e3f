"""Paired masked image modelling (pMIM, paper Sec. 3.2 and 4.1) and its transfer to the matcher.

Both views of a pair are masked with random 32x32-pixel patches (ratio ``r1`` for the source,
``r2`` for the support, ``r2`` annealed linearly to 0) at the stride-2 encoder features, where a
learnable mask token replaces the masked cells. The encoder E, the pMIM block T and the LoFTR
block L (whose cross attention lets each view borrow from the other) complete the features;
pretext refiners R' at strides 8 and 4 predict full-resolution residual RGB from one view's
feature alone, accumulated coarse to fine. The loss is L1 on raw pixels. The support view has
its own BatchNorm layers, whose statistics (of nearly unmasked images at the end of the
schedule) are the ones transferred to the matcher.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from ..devices import resolve_device
from ..model.config import PMatchConfig, config_from_dict, config_to_dict, get_preset
from ..model.modes import evaluation_mode
from ..model.pmatch import IMAGENET_MEAN, IMAGENET_STD, PMatch, attend_and_stack, normalize_image
from ..model.refiner import ConvRefiner, DepthwiseBlock, PretextRefiner
from ..synthetic.homography_pairs import HomographyConfig
from ..synthetic.photometric import PhotometricConfig
from ..synthetic.planar_scenes import ScenePairConfig
from .finetune import SyntheticPairs, training_pairs
from .loop import Schedule, train

PRETEXT_SCALES = (8, 4)


class DualBatchNorm2d(nn.Module):
    """Two BatchNorm layers, one per view of a pair; ``active`` selects the one in use."""

    def __init__(self, norm: nn.BatchNorm2d) -> None:
        super().__init__()
        self.views = nn.ModuleList([copy.deepcopy(norm), copy.deepcopy(norm)])
        self.active = 0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalises ``x`` with the statistics of the active view."""
        return self.views[self.active](x)


def split_batchnorms(module: nn.Module) -> nn.Module:
    """Replace every ``BatchNorm2d`` inside ``module`` by a :class:`DualBatchNorm2d` (in place)."""
    for name, child in module.named_children():
        if isinstance(child, nn.BatchNorm2d):
            setattr(module, name, DualBatchNorm2d(child))
        else:
            split_batchnorms(child)
    return module


def merge_batchnorms(module: nn.Module, view: int) -> nn.Module:
    """Replace every :class:`DualBatchNorm2d` by its BatchNorm of ``view`` (in place)."""
    for name, child in module.named_children():
        if isinstance(child, DualBatchNorm2d):
            setattr(module, name, child.views[view])
        else:
            merge_batchnorms(child, view)
    return module


def select_view(module: nn.Module, view: int) -> None:
    """Make every :class:`DualBatchNorm2d` inside ``module`` use the BatchNorm of ``view``."""
    for child in module.modules():
        if isinstance(child, DualBatchNorm2d):
            child.active = view


def random_patch_mask(batch: int, size_hw: tuple[int, int], patch: int, ratio: float,
                      generator: torch.Generator | None = None, device: torch.device | None = None) -> torch.Tensor:
    """SimMIM masks: ``round(ratio * cells)`` random ``patch x patch`` cells per image, ``(B, H, W)`` bool.

    ``H`` and ``W`` must be multiples of ``patch``.
    """
    h, w = size_hw
    if h % patch or w % patch:
        raise ValueError(f"image size {size_hw} must be a multiple of the mask patch {patch}")
    cells = (h // patch) * (w // patch)
    count = int(round(ratio * cells))
    order = torch.rand(batch, cells, generator=generator, device=device).argsort(dim=1)
    mask = order < count  # a random subset of exactly `count` cells per image
    mask = mask.view(batch, h // patch, w // patch)
    return mask.repeat_interleave(patch, 1).repeat_interleave(patch, 2)


class PMIMNet(nn.Module):
    """The pMIM pretext network: E, T, L of a PMatch config, a mask token and R' at strides 8, 4."""

    def __init__(self, config: PMatchConfig) -> None:
        super().__init__()
        self.config = config
        matcher = PMatch(config)
        self.encoder = split_batchnorms(matcher.encoder)
        self.pmim_transformer = matcher.pmim_transformer
        self.matching_transformer = matcher.matching_transformer
        self.mask_token = nn.Parameter(torch.zeros(config.encoder.widths[0]))
        refiners = {r.scale: r for r in config.refiners}
        self.pretext_refiners = split_batchnorms(nn.ModuleDict({
            str(s): PretextRefiner(config.feature_dim(s), refiners[s].hidden_multiplier, refiners[s].hidden_blocks,
                                   refiners[s].kernel_size)
            for s in PRETEXT_SCALES
        }))
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.to(memory_format=torch.channels_last)

    def _encode(self, image: torch.Tensor, mask: torch.Tensor, view: int) -> dict[int, torch.Tensor]:
        select_view(self.encoder, view)
        stem = self.encoder.stem(normalize_image(image, self.mean, self.std))
        cell_mask = F.interpolate(mask[:, None].float(), size=stem.shape[-2:], mode="nearest")
        stem = stem * (1 - cell_mask) + self.mask_token.view(1, -1, 1, 1) * cell_mask
        return self.encoder.pyramid(stem)

    def forward(self, image0: torch.Tensor, image1: torch.Tensor, mask0: torch.Tensor,
                mask1: torch.Tensor) -> dict[int, tuple[torch.Tensor, torch.Tensor]]:
        """Accumulated reconstructions ``{s: (I0^s, I1^s)}``, each ``(B, 3, H, W)``, for s = 8, 4.

        Args:
            image0: ``(B, 3, H, W)`` RGB in [0, 1], the source view.
            image1: ``(B, 3, H, W)`` RGB in [0, 1], the support view.
            mask0: ``(B, H, W)`` bool, True where the source view is masked.
            mask1: ``(B, H, W)`` bool, True where the support view is masked.
        """
        pyramid0, pyramid1 = self._encode(image0, mask0, 0), self._encode(image1, mask1, 1)
        attend_and_stack(self.pmim_transformer, self.matching_transformer, pyramid0, pyramid1)
        size = image0.shape[-2:]
        reconstructions: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        accumulated = [torch.zeros_like(image0), torch.zeros_like(image1)]
        for scale in PRETEXT_SCALES:
            refiner = self.pretext_refiners[str(scale)]
            for view, pyramid in enumerate((pyramid0, pyramid1)):
                select_view(refiner, view)
                residual = F.interpolate(refiner(pyramid[scale]), size=size, mode="bilinear", align_corners=False)
                accumulated[view] = accumulated[view] + residual
            reconstructions[scale] = (accumulated[0], accumulated[1])
        return reconstructions


def reconstruction_loss(reconstructions: dict[int, tuple[torch.Tensor, torch.Tensor]], image0: torch.Tensor,
                        image1: torch.Tensor, mask0: torch.Tensor, mask1: torch.Tensor,
                        region: str = "masked") -> torch.Tensor:
    """``sum_s (|I0^s - I0|_1 + |I1^s - I1|_1) / N`` over the pixels of ``region``.

    ``region="masked"`` averages over the masked pixels of each view (SimMIM); ``"all"`` over every
    pixel. A view without masked pixels contributes 0 under ``"masked"``.
    """
    total = image0.new_zeros(())
    for recon0, recon1 in reconstructions.values():
        for recon, image, mask in ((recon0, image0, mask0), (recon1, image1, mask1)):
            error = (recon - image).abs().mean(dim=1)  # (B, H, W), mean over RGB
            weight = mask.float() if region == "masked" else torch.ones_like(error)
            total = total + (error * weight).sum() / weight.sum().clamp(min=1)
    return total


@dataclass(frozen=True)
class PretrainConfig(Schedule):
    """A pMIM run (see also :class:`Schedule`).

    Attributes:
        preset: architecture (a :data:`PRESETS` name) of the matcher the run initialises.
        mask_patch: side of the square mask patches in pixels (32 in the paper).
        source_ratio: r1, constant.
        support_ratio: initial r2, annealed linearly to 0 over ``anneal_fraction`` of the steps.
        loss_region: ``"masked"`` (SimMIM) or ``"all"`` pixels.
        homography: the pair generator (image size and views); its ground truth is unused.
        scene_fraction: share of the rendered 3-D scene pairs among the synthetic ones.
        scenes: the kinds of rendered scenes and how their cameras differ, as in finetuning.
        real_data: real pairs to mix in, as in finetuning; any spec works,
            ``pairs:PAIRS_TXT:IMAGES`` (a user's own pair list) included, since pMIM needs no
            ground truth.
        real_fraction: share of the real pairs among all pairs (with ``real_data``).
    """

    preset: str = "small"
    mask_patch: int = 32
    source_ratio: float = 0.75
    support_ratio: float = 0.75
    anneal_fraction: float = 1.0
    loss_region: str = "masked"
    scene_fraction: float = 0.5
    scenes: ScenePairConfig = field(default_factory=ScenePairConfig)
    real_data: str = ""
    real_fraction: float = 0.5
    homography: HomographyConfig = field(default_factory=lambda: HomographyConfig(image_size=(192, 256)))
    photometric: PhotometricConfig = field(default_factory=PhotometricConfig)

    def __post_init__(self) -> None:
        height, width = self.homography.image_size
        if height % self.mask_patch or width % self.mask_patch:
            raise ValueError(f"pMIM needs homography.image_size ({height}, {width}) to be a multiple of mask_patch "
                             f"({self.mask_patch}) in both dimensions")


def support_ratio(step: int, config: PretrainConfig) -> float:
    """r2 at ``step``: linear from ``support_ratio`` to 0 over ``anneal_fraction`` of the run."""
    progress = min(step / max(config.anneal_fraction * config.steps, 1), 1.0)
    return config.support_ratio * (1.0 - progress)


def load_pmim(state: dict[str, Any]) -> PMIMNet:
    """A :class:`PMIMNet` from its saved state (``{"config", "state_dict"}``), strictly."""
    if not isinstance(state, dict) or "config" not in state or "state_dict" not in state:
        raise ValueError("not a pMIM checkpoint: expected 'config' and 'state_dict' entries")
    model = PMIMNet(config_from_dict(state["config"]))
    model.load_state_dict(state["state_dict"], strict=True)
    return model


class PretrainTask:
    """pMIM as a :class:`pmatch_sfm.training.loop.Task`; the pairs' ground truth is ignored."""

    def __init__(self, config: PretrainConfig) -> None:
        self.config = config
        self.dataset = training_pairs(config, needs_truth=False)
        val_set = SyntheticPairs.for_training(config, "val")
        self.val_pairs = [val_set[i] for i in range(config.val_pairs)]

    def build(self, state: dict[str, Any] | None) -> PMIMNet:
        """The pMIM network: resumed from ``state``, else randomly initialised from the preset."""
        return PMIMNet(get_preset(self.config.preset)) if state is None else load_pmim(state)

    def state(self, model: PMIMNet) -> dict[str, Any]:
        """The network's config and weights, as stored in ``last.pth``."""
        return {"config": config_to_dict(model.config), "state_dict": model.state_dict()}

    def _masks(self, batch: int, size: tuple[int, int], ratios: tuple[float, float], generator: torch.Generator,
               device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
        return tuple(random_patch_mask(batch, size, self.config.mask_patch, r, generator, device) for r in ratios)

    def loss(self, model: PMIMNet, batch: dict[str, torch.Tensor], step: int,
             generator: torch.Generator) -> tuple[torch.Tensor, dict[str, float]]:
        """The masked reconstruction loss of one batch, with the support view's mask ratio at ``step``."""
        image0, image1 = batch["image0"], batch["image1"]
        r2 = support_ratio(step, self.config)
        mask0, mask1 = self._masks(image0.shape[0], tuple(image0.shape[-2:]), (self.config.source_ratio, r2),
                                   generator, image0.device)
        loss = reconstruction_loss(model(image0, image1, mask0, mask1), image0, image1, mask0, mask1,
                                   self.config.loss_region)
        return loss, {"total": float(loss.detach()), "support_ratio": r2}

    @torch.no_grad()
    def validate(self, model: PMIMNet) -> dict[str, float]:
        """Mean L1 reconstruction error of the masked source pixels on the validation pairs."""
        generator = torch.Generator().manual_seed(self.config.seed)
        errors = []
        with evaluation_mode(model):
            for pair in self.val_pairs:
                image0, image1 = pair["image0"][None].to(model.mask_token.device), pair["image1"][None].to(
                    model.mask_token.device)
                mask0, mask1 = (m.to(image0.device) for m in self._masks(
                    1, tuple(image0.shape[-2:]), (self.config.source_ratio, 0.0), generator, torch.device("cpu")))
                recon = model(image0, image1, mask0, mask1)[PRETEXT_SCALES[-1]][0]
                region = mask0 if mask0.any() else torch.ones_like(mask0)  # r1 = 0: score every pixel
                errors.append(float((recon - image0).abs().mean(1)[region].mean()))
        return {"masked_l1": sum(errors) / len(errors)}

    def score(self, metrics: dict[str, float]) -> float:
        """What ``best.pth`` maximises: the negated masked L1 error."""
        return -metrics["masked_l1"]

    def save_best(self, model: PMIMNet, path: Path, metadata: dict[str, Any]) -> None:
        """Writes ``best.pth``: the network's state with the loop's metadata."""
        torch.save({**self.state(model), "metadata": metadata}, path)


def pretrain(run_dir: Path, config: PretrainConfig, device: str | None = None,
             max_minutes: float | None = None) -> Path:
    """Train (or resume) a pMIM run in ``run_dir``; returns the path of its ``best.pth``."""
    return train(run_dir, config, PretrainTask(config), resolve_device(device), max_minutes)


# ------------------------------------------------------------------------------------- transfer
def _transfer_depthwise_block(target: DepthwiseBlock, source: DepthwiseBlock) -> None:
    """Copy ``source`` into the first input channels of ``target`` and again into the next ones.

    Depth-wise kernels and BatchNorm entries of both copies take ``source``'s values; the 1x1
    convolution gets ``source``'s as two diagonal blocks, and the transferred output channels read
    nothing else, so at initialisation they compute exactly what R' computed on each feature.
    """
    width = source[0].out_channels  # hidden channels of the single-view block
    span = slice(0, 2 * width)
    with torch.no_grad():
        dw_t, dw_s = target[0], source[0]
        dw_t.weight[span] = torch.cat([dw_s.weight, dw_s.weight])
        dw_t.bias[span] = torch.cat([dw_s.bias, dw_s.bias])
        norm_t, norm_s = target[1], source[1]
        for name in ("weight", "bias", "running_mean", "running_var"):
            getattr(norm_t, name)[span] = torch.cat([getattr(norm_s, name)] * 2)
        pw_t, pw_s = target[3], source[3]
        pw_t.weight[span] = 0.0
        pw_t.weight[:width, :width] = pw_s.weight
        pw_t.weight[width:2 * width, width:2 * width] = pw_s.weight
        pw_t.bias[span] = torch.cat([pw_s.bias, pw_s.bias])


def transfer_refiner(target: ConvRefiner, source: PretextRefiner) -> None:
    """Initialise R from R' (paper Fig. 3).

    The per-channel kernels are duplicated for the warped support feature; displacement and
    correlation channels and the output layer stay as they are.
    """
    _transfer_depthwise_block(target.block1, source.block1)
    for block_t, block_s in zip(target.hidden_blocks, source.hidden_blocks, strict=True):
        _transfer_depthwise_block(block_t, block_s)


def transfer_to_matcher(pmim: PMIMNet, include_refiners: bool = True) -> PMatch:
    """A matcher initialised from a pMIM network.

    The encoder (with the support view's BatchNorm), T and L are always copied; with
    ``include_refiners`` (the paper's full transfer) the stride-8 and stride-4 refiners are
    initialised from R'. Everything else (decoder D, M(X), the stride-2 and stride-1 refiners)
    keeps its random initialisation.
    """
    matcher = PMatch(pmim.config)
    encoder = merge_batchnorms(copy.deepcopy(pmim.encoder), view=1)
    matcher.encoder.load_state_dict(encoder.state_dict(), strict=True)
    matcher.pmim_transformer.load_state_dict(pmim.pmim_transformer.state_dict(), strict=True)
    matcher.matching_transformer.load_state_dict(pmim.matching_transformer.state_dict(), strict=True)
    if include_refiners:
        pretext = merge_batchnorms(copy.deepcopy(pmim.pretext_refiners), view=1)
        for scale in PRETEXT_SCALES:
            transfer_refiner(matcher.refiners[str(scale)], pretext[str(scale)])
    return matcher
