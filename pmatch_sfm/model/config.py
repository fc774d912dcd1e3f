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
SIMILARITY_NORMALIZERS = ("sqrt_dim", "dim")
REVERSE_PASSES = ("shared", "swapped")
RESIZE_FILTERS = ("bilinear", "pil_bicubic")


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
        temperature: gamma in ``C = <f0, f1> / n / gamma``.
        similarity_normalizer: ``n``: ``"sqrt_dim"`` (sqrt(d), the weights trained here) or ``"dim"``
            (d, the release: its code divides each token by sqrt(d) before the dot product).
        embedding_dim: channels of the learnable Fourier embedding M(X) of the support grid.
        embedding_frequency: M(X) = cos(embedding_frequency * pi * conv1x1(X)).
        decoder_dim: internal width of the decoder D.
    """

    temperature: float = 0.1
    similarity_normalizer: str = "sqrt_dim"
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
    """The whole network, how its reverse direction is computed, and its default inference settings.

    The defaults of the behaviour fields (``reverse_pass``, ``resize_filter``,
    ``coarse_certainty_factor``, ``clamp_warp`` and ``global_matcher.similarity_normalizer``) are
    those the weights trained here were trained with, so that checkpoints written before these
    fields existed load unchanged; the ``official`` preset sets the release's values.

    Attributes:
        encoder: the ResNet-FPN encoder E.
        transformer: the attention blocks T and L.
        global_matcher: the CFGM head.
        refiners: one entry per refined stride, coarse to fine; must be (8, 4, 2, 1).
        working_size: default long side (pixels) images are resized to in ``match``, keeping
            their aspect ratio.
        upsample_size: default long side of ``match``'s extra stride-1 refinement pass; the pass
            runs by default only where this is larger than the working size (``None``: never).
        fixed_working_size: ``(H, W)`` that ``match`` stretches both images to, ignoring their
            aspect ratio, as the release does; ``None``: ``working_size`` applies.
        fixed_upsample_size: ``(H, W)`` of the upsample pass, stretched likewise; ``None``:
            ``upsample_size`` applies.
        reverse_pass: how symmetric matching gets image 1 -> image 0: ``"shared"`` takes the
            softmax of the forward similarity along its other axis (one pass through L);
            ``"swapped"`` runs L, the similarity and the decoder again with image 1 as the query,
            as the release does (L's cross layers update the query first, so the result differs).
        resize_filter: ``"bilinear"`` (antialiased) or ``"pil_bicubic"`` (PIL's bicubic resize of
            8-bit images, which the release uses) for the resizes of ``match``.
        coarse_certainty_factor: ``match`` returns ``sigmoid(c1 - f * L * (L < 0))`` with ``c1``
            the final certainty logit and ``L`` the stride-8 one upsampled; the release uses
            f = 0.5 (ScanNet) or 0.8 (MegaDepth); 0 leaves ``sigmoid(c1)``.
        clamp_warp: clamp ``match``'s warps to [-1, 1] (the release); the certainty is 0 where
            the unclamped warp leaves the image either way.
    """

    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    transformer: TransformerConfig = field(default_factory=TransformerConfig)
    global_matcher: GlobalMatcherConfig = field(default_factory=GlobalMatcherConfig)
    refiners: tuple[RefinerConfig, ...] = field(default_factory=_official_refiners)
    working_size: int = 720
    upsample_size: int | None = None
    fixed_working_size: tuple[int, int] | None = None
    fixed_upsample_size: tuple[int, int] | None = None
    reverse_pass: str = "shared"
    resize_filter: str = "bilinear"
    coarse_certainty_factor: float = 0.0
    clamp_warp: bool = False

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
        for name in ("fixed_working_size", "fixed_upsample_size"):
            size = getattr(self, name)
            if size is not None and (len(size) != 2 or any(side <= 0 or side % 8 for side in size)):
                raise ValueError(f"{name} must be None or (H, W) with positive multiples of 8, got {size}")
        if self.global_matcher.similarity_normalizer not in SIMILARITY_NORMALIZERS:
            raise ValueError(f"similarity_normalizer must be one of {SIMILARITY_NORMALIZERS}, "
                             f"got {self.global_matcher.similarity_normalizer!r}")
        if self.reverse_pass not in REVERSE_PASSES:
            raise ValueError(f"reverse_pass must be one of {REVERSE_PASSES}, got {self.reverse_pass!r}")
        if self.resize_filter not in RESIZE_FILTERS:
            raise ValueError(f"resize_filter must be one of {RESIZE_FILTERS}, got {self.resize_filter!r}")
        if self.coarse_certainty_factor < 0:
            raise ValueError(f"coarse_certainty_factor must be >= 0, got {self.coarse_certainty_factor}")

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


OFFICIAL_SETTINGS: dict[str, dict[str, Any]] = {
    # The authors' MegaDepth benchmark and demo: 664x872, finest refiner again at 864x1152.
    "megadepth": {"fixed_working_size": (664, 872), "fixed_upsample_size": (864, 1152),
                  "coarse_certainty_factor": 0.8},
    # The authors' ScanNet benchmark: 480x640, no upsample pass.
    "scannet": {"fixed_working_size": (480, 640), "fixed_upsample_size": None,
                "coarse_certainty_factor": 0.5},
    # The MegaDepth settings with each image's aspect ratio kept (long sides 872 and 1152).
    "any-size": {"fixed_working_size": None, "fixed_upsample_size": None, "working_size": 872,
                 "upsample_size": 1152, "coarse_certainty_factor": 0.8},
}
"""Named inference settings for the released checkpoints (fields of :class:`PMatchConfig`)."""

DEFAULT_OFFICIAL_SETTINGS = "megadepth"

# What the release computes, beside its layout (the PMatchConfig defaults).
_OFFICIAL_BEHAVIOUR: dict[str, Any] = {
    "global_matcher": GlobalMatcherConfig(similarity_normalizer="dim"),
    "reverse_pass": "swapped", "resize_filter": "pil_bicubic", "clamp_warp": True,
    **OFFICIAL_SETTINGS[DEFAULT_OFFICIAL_SETTINGS],
}


def with_official_settings(config: PMatchConfig, settings: str) -> PMatchConfig:
    """``config`` with the named entry of :data:`OFFICIAL_SETTINGS`; ``ValueError`` for unknown names."""
    if settings not in OFFICIAL_SETTINGS:
        raise ValueError(f"unknown official settings {settings!r}; use one of {sorted(OFFICIAL_SETTINGS)}")
    return dataclasses.replace(config, **OFFICIAL_SETTINGS[settings])


PRESETS: dict[str, PMatchConfig] = {
    # The released network (pmatch_mega.pth / pmatch_scannet.pth), 42.6 M parameters, computing
    # what the authors' code computes, with their MegaDepth inference settings.
    "official": PMatchConfig(**_OFFICIAL_BEHAVIOUR),
    # The released layout with the paper's pMIM stem (3x3, so masked patches do not leak).
    "official-pmim": PMatchConfig(encoder=EncoderConfig(stem_kernel=3), **_OFFICIAL_BEHAVIOUR),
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
