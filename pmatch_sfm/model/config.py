"""Frozen configuration of the PMatch network and its named presets.

Every dimension of the network is read from a :class:`PMatchConfig`; presets are data, not code.
A checkpoint stores ``dataclasses.asdict(config)`` and :func:`config_from_dict` rebuilds it,
rejecting unknown or missing keys so that a typo can never be silently ignored.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from ..configuration import from_dict

ATTENTION_TYPES = ("linear", "full")
LAYER_TYPES = ("self", "cross")


@dataclass(frozen=True)
class EncoderConfig:
    """ResNet-FPN encoder E producing features at strides 2, 4 and 8.

    Attributes:
        stem_kernel: kernel of the stride-2 stem convolution (7 in the release, 3 for pMIM).
        widths: channels of the stride-2, stride-4 and stride-8 outputs.
        blocks_per_stage: BasicBlocks per stage.
    """

    stem_kernel: int = 7
    widths: tuple[int, int, int] = (128, 196, 320)
    blocks_per_stage: int = 2


@dataclass(frozen=True)
class TransformerConfig:
    """Attention blocks at stride 8: T (pMIM completion) then L (LoFTR self/cross).

    The model width is the encoder's stride-8 width.

    Attributes:
        num_heads: attention heads of every layer.
        pmim_layers: layer types of T (``"self"`` only in the release).
        pmim_attention: ``"linear"`` (elu+1 kernel) or ``"full"`` (softmax) attention in T.
        matching_layers: layer types of L, applied in order.
    """

    num_heads: int = 8
    pmim_layers: tuple[str, ...] = ("self",)
    pmim_attention: str = "linear"
    matching_layers: tuple[str, ...] = ("cross", "self", "cross", "self", "cross", "self", "cross")


@dataclass(frozen=True)
class GlobalMatcherConfig:
    """Cross-frame global matching (CFGM) at stride 8.

    Attributes:
        temperature: gamma in C = <f1, f2> / sqrt(d) / gamma.
        embedding_dim: channels of the learnable Fourier embedding M(X) of the support grid.
        embedding_frequency: M(X) = cos(embedding_frequency * pi * conv1x1(X)).
        decoder_dim: internal width of the decoder D.
    """

    temperature: float = 0.1
    embedding_dim: int = 256
    embedding_frequency: float = 8.0
    decoder_dim: int = 384


@dataclass(frozen=True)
class RefinerConfig:
    """One depth-wise convolutional refiner R at a given stride.

    Attributes:
        scale: stride of the features it refines (8, 4, 2 or 1).
        displacement_dim: channels of the 1x1-conv embedding of (flow - source grid).
        corr_radius: radius of the local correlation window, or 0 for none.
        hidden_blocks: depth-wise blocks after the first block.
        hidden_multiplier: hidden width as a multiple of the input width.
        kernel_size: spatial kernel of the depth-wise convolutions.
    """

    scale: int
    displacement_dim: int
    corr_radius: int = 0
    hidden_blocks: int = 8
    hidden_multiplier: int = 1
    kernel_size: int = 5


def _official_refiners() -> tuple[RefinerConfig, ...]:
    return (
        RefinerConfig(scale=8, displacement_dim=64, corr_radius=3),
        RefinerConfig(scale=4, displacement_dim=32, corr_radius=2),
        RefinerConfig(scale=2, displacement_dim=16),
        RefinerConfig(scale=1, displacement_dim=6, hidden_multiplier=2),
    )


@dataclass(frozen=True)
class PMatchConfig:
    """The whole network plus its default inference resolution.

    Attributes:
        encoder, transformer, global_matcher: see their classes.
        refiners: one entry per refined stride, coarse to fine; must be (8, 4, 2, 1).
        working_size: default long side (pixels) images are resized to in ``match``.
        upsample_size: default long side of ``match``'s extra stride-1 refinement pass; the pass
            runs by default only where this is larger than the working size (``None``: never).
    """

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    transformer: TransformerConfig = field(default_factory=TransformerConfig)
    global_matcher: GlobalMatcherConfig = field(default_factory=GlobalMatcherConfig)
    refiners: tuple[RefinerConfig, ...] = field(default_factory=_official_refiners)
    working_size: int = 720
    upsample_size: int | None = None

    def __post_init__(self) -> None:
        scales = tuple(r.scale for r in self.refiners)
        if scales != (8, 4, 2, 1):
            raise ValueError(f"refiners must cover strides (8, 4, 2, 1) in that order, got {scales}")
        if self.encoder.stem_kernel % 2 != 1:
            raise ValueError(f"encoder.stem_kernel must be odd, got {self.encoder.stem_kernel}")
        if self.model_dim % self.transformer.num_heads:
            raise ValueError(
                f"encoder stride-8 width {self.model_dim} is not divisible by "
                f"{self.transformer.num_heads} heads"
            )
        if self.transformer.pmim_attention not in ATTENTION_TYPES:
            raise ValueError(f"pmim_attention must be one of {ATTENTION_TYPES}")
        for name in self.transformer.pmim_layers + self.transformer.matching_layers:
            if name not in LAYER_TYPES:
                raise ValueError(f"unknown transformer layer type {name!r}; use one of {LAYER_TYPES}")
        if self.working_size % 8:
            raise ValueError(f"working_size must be a multiple of 8, got {self.working_size}")
        if self.upsample_size is not None and (self.upsample_size <= 0 or self.upsample_size % 8):
            raise ValueError(f"upsample_size must be None or a positive multiple of 8, got {self.upsample_size}")

    @property
    def model_dim(self) -> int:
        """Width of the stride-8 features and of every attention layer."""
        return self.encoder.widths[2]

    def feature_dim(self, scale: int) -> int:
        """Channels of the per-image feature map the refiner at ``scale`` consumes.

        Stride 8 concatenates the attention output with the FPN feature; stride 1 is the
        normalised RGB image.
        """
        widths = {8: 2 * self.model_dim, 4: self.encoder.widths[1], 2: self.encoder.widths[0], 1: 3}
        return widths[scale]

    def refiner_input_dim(self, refiner: RefinerConfig) -> int:
        """Input channels of a refiner: source, warped support, displacement, correlation."""
        corr = (2 * refiner.corr_radius + 1) ** 2 if refiner.corr_radius else 0
        return 2 * self.feature_dim(refiner.scale) + refiner.displacement_dim + corr


PRESETS: dict[str, PMatchConfig] = {
    # The released network (pmatch_mega.pth / pmatch_scannet.pth), 42.6 M parameters.
    "official": PMatchConfig(),
    # The released layout with the paper's pMIM stem (3x3, so masked patches do not leak).
    "official-pmim": PMatchConfig(encoder=EncoderConfig(stem_kernel=3)),
    # The CPU default: the same components, narrowed and made shallower.
    "small": PMatchConfig(
        encoder=EncoderConfig(stem_kernel=3, widths=(16, 32, 96), blocks_per_stage=1),
        transformer=TransformerConfig(
            num_heads=4, matching_layers=("self", "cross", "self", "cross")
        ),
        global_matcher=GlobalMatcherConfig(embedding_dim=64, decoder_dim=96),
        refiners=(
            RefinerConfig(scale=8, displacement_dim=16, corr_radius=2, hidden_blocks=1),
            RefinerConfig(scale=4, displacement_dim=8, corr_radius=2, hidden_blocks=1),
            RefinerConfig(scale=2, displacement_dim=8, hidden_blocks=0),
            RefinerConfig(scale=1, displacement_dim=6, hidden_blocks=0),
        ),
        working_size=640,
    ),
}
# ``small`` with a radius-2 correlation window in the stride-2 refiner, which has none there: a
# candidate for sharper warps at depth edges (model card). ``pmatch-sfm train widen`` grows
# ``small`` weights into it without changing what they compute.
PRESETS["small-corr2"] = dataclasses.replace(PRESETS["small"], refiners=tuple(
    dataclasses.replace(r, corr_radius=2) if r.scale == 2 else r for r in PRESETS["small"].refiners))


def get_preset(name: str) -> PMatchConfig:
    """Return the named preset; raise ``KeyError`` listing the known names otherwise."""
    try:
        return PRESETS[name]
    except KeyError:
        raise KeyError(f"unknown preset {name!r}; known presets: {sorted(PRESETS)}") from None


def config_to_dict(config: PMatchConfig) -> dict[str, Any]:
    """Plain-data form of a config (for checkpoints and JSON)."""
    return dataclasses.asdict(config)


def config_from_dict(data: Mapping[str, Any]) -> PMatchConfig:
    """Rebuild a :class:`PMatchConfig` from :func:`config_to_dict` output.

    Missing keys take their defaults; unknown keys raise ``ValueError``.
    """
    return from_dict(PMatchConfig, data)
