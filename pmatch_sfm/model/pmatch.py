"""The PMatch dense matcher: network, inference API and checkpoint entry points."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from .. import images as image_io
from ..coordinates import inside_image
from ..devices import resolve_device
from .attention import FeatureTransformer, sine_positional_encoding
from .checkpoint import (
    WeightsFile,
    check_state_dict,
    load_weights_file,
    make_checkpoint,
    official_state,
    parse_weights,
    read_checkpoint,
    to_official_names,
)
from .config import (
    DEFAULT_OFFICIAL_SETTINGS,
    PMatchConfig,
    config_to_dict,
    get_preset,
    with_official_settings,
)
from .encoder import ResNetFPN
from .global_matcher import GlobalMatcher
from .modes import evaluation_mode
from .refiner import ConvRefiner
from .result import MatchResult, SparseMatches
from .sampling import DEFAULT_NUM_MATCHES, sample_matches

SCALES = (8, 4, 2, 1)
Pyramid = dict[int, torch.Tensor]
"""Feature maps by stride, ``{s: (B, C_s, H/s, W/s)}`` (see :meth:`PMatch.encode`)."""
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass
class DenseDirection:
    """Per-scale predictions of one matching direction (source -> support).

    Attributes:
        warps: ``{s: (B, 2, H/s, W/s)}`` normalised support coordinates of each source pixel.
        certainty_logits: ``{s: (B, 1, H/s, W/s)}`` accumulated certainty logits.
    """

    warps: dict[int, torch.Tensor]
    certainty_logits: dict[int, torch.Tensor]


@dataclass
class PMatchOutput:
    """Output of :meth:`PMatch.forward`.

    Attributes:
        forward: image 0 -> image 1 predictions.
        backward: image 1 -> image 0 predictions, or ``None`` when not symmetric.
        similarity: ``(B, N0, N1)`` correlation logits at stride 8 (N = (H/8)*(W/8), row-major)
            with image 0 as the query; its dual softmax is the matrix of
            ``training.losses.global_matching_loss``.
        reverse_similarity: ``(B, N1, N0)`` logits of the swapped pass (image 1 as the query) when
            ``config.reverse_pass == "swapped"`` and matching is symmetric, else ``None``.
    """

    forward: DenseDirection
    backward: DenseDirection | None
    similarity: torch.Tensor
    reverse_similarity: torch.Tensor | None = None


def _cat_pyramids(a: dict[int, torch.Tensor], b: dict[int, torch.Tensor]) -> dict[int, torch.Tensor]:
    return {s: torch.cat([a[s], b[s]]) for s in a}


def _halves(m: dict[int, torch.Tensor]) -> tuple[dict[int, torch.Tensor], dict[int, torch.Tensor]]:
    """Split every tensor of a per-scale dict in two along the batch dimension."""
    pairs = {s: t.chunk(2) for s, t in m.items()}
    return {s: p[0] for s, p in pairs.items()}, {s: p[1] for s, p in pairs.items()}


def _split_direction(d: DenseDirection) -> tuple[DenseDirection, DenseDirection]:
    (w0, w1), (c0, c1) = _halves(d.warps), _halves(d.certainty_logits)
    return DenseDirection(w0, c0), DenseDirection(w1, c1)


def normalize_image(image: torch.Tensor, mean: torch.Tensor, std: torch.Tensor) -> torch.Tensor:
    """``(image - mean) / std`` of RGB images ``(B, 3, H, W)``, channels-last for the convolutions."""
    return ((image - mean) / std).contiguous(memory_format=torch.channels_last)


def attend_and_stack(pmim_transformer: FeatureTransformer, matching_transformer: FeatureTransformer,
                     pyramid0: dict[int, torch.Tensor], pyramid1: dict[int, torch.Tensor]
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """T then L on the stride-8 features of two pyramids, with sine positional encoding.

    Replaces each ``pyramid[8]`` ``(B, D, h, w)`` (in place) by the coarse feature
    concat[attention output, FPN feature] ``(B, 2D, h, w)`` and returns the attention tokens
    ``(B, h*w, D)`` of both images.
    """
    def tokens(x: torch.Tensor) -> torch.Tensor:
        pos = sine_positional_encoding(x.shape[1], *x.shape[-2:], device=x.device, dtype=x.dtype)
        return (x + pos).flatten(2).transpose(1, 2)

    t0, t1 = matching_transformer(*pmim_transformer(tokens(pyramid0[8]), tokens(pyramid1[8])))
    for pyramid, t in ((pyramid0, t0), (pyramid1, t1)):
        h, w = pyramid[8].shape[-2:]
        pyramid[8] = torch.cat([t.transpose(1, 2).reshape(t.shape[0], -1, h, w), pyramid[8]], dim=1)
    return t0, t1


class PMatch(nn.Module):
    """PMatch (Zhu & Liu, CVPR 2023) built from a :class:`PMatchConfig`.

    ``forward`` is the differentiable network on working-resolution tensors (used by training);
    ``match`` and ``sample`` are the user-facing inference API.
    """

    def __init__(self, config: PMatchConfig) -> None:
        super().__init__()
        self.config = config
        self.metadata: dict[str, Any] = {}
        dim = config.model_dim
        t = config.transformer
        self.encoder = ResNetFPN(config.encoder)
        self.pmim_transformer = FeatureTransformer(dim, t.num_heads, t.pmim_layers, t.pmim_attention)
        self.matching_transformer = FeatureTransformer(dim, t.num_heads, t.matching_layers, "linear")
        self.global_matcher = GlobalMatcher(config.global_matcher, config.feature_dim(8))
        self.refiners = nn.ModuleDict({
            str(r.scale): ConvRefiner(
                in_dim=config.refiner_input_dim(r),
                hidden_dim=config.refiner_input_dim(r) * r.hidden_multiplier,
                displacement_dim=r.displacement_dim, corr_radius=r.corr_radius,
                hidden_blocks=r.hidden_blocks, kernel_size=r.kernel_size)
            for r in config.refiners
        })
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        # Channels-last convolutions are ~1.5x faster on CPU (depth-wise ones 3x) and no slower
        # on GPU; loading a state_dict keeps this layout.
        self.to(memory_format=torch.channels_last)

    # ------------------------------------------------------------------ construction and io
    @classmethod
    def from_preset(cls, name: str = "small") -> PMatch:
        """A randomly initialised network of a named preset (``"small"`` or ``"official"``)."""
        return cls(get_preset(name))

    @classmethod
    def from_weights(cls, weights: WeightsFile) -> PMatch:
        """Build the model a :class:`WeightsFile` describes and load its tensors strictly."""
        model = cls(weights.config)
        model.load_state_dict_strict(weights.state_dict, weights.source)
        model.metadata = dict(weights.metadata)
        return model

    @classmethod
    def from_checkpoint(cls, path: str | Path) -> PMatch:
        """Load a checkpoint file (ours, or an official one with its default settings), strictly."""
        return cls.from_weights(load_weights_file(path))

    @classmethod
    def from_checkpoint_dict(cls, checkpoint: dict[str, Any], source: str = "checkpoint") -> PMatch:
        """Build a model from a loaded checkpoint dictionary (ours, or an official state_dict), strictly."""
        return cls.from_weights(parse_weights(checkpoint, source))

    @classmethod
    def load_official(cls, path: str | Path, settings: str = DEFAULT_OFFICIAL_SETTINGS) -> PMatch:
        """Load an official release file (``pmatch_mega.pth`` / ``pmatch_scannet.pth``) strictly.

        The model computes what the authors' code computes (``official`` preset).

        Args:
            path: the released state_dict file.
            settings: the inference settings of :meth:`match` (:data:`config.OFFICIAL_SETTINGS`):
                ``"megadepth"`` (default: the authors' demo and MegaDepth benchmark, 664x872 plus
                a stride-1 pass at 864x1152), ``"scannet"`` (their ScanNet benchmark, 480x640), or
                ``"any-size"`` (the MegaDepth settings with each image's aspect ratio kept).

        Returns:
            The model, on the CPU.
        """
        with_official_settings(get_preset("official"), settings)  # unknown names fail before reading
        obj = read_checkpoint(path)
        if official_state(obj) is None:
            raise ValueError(f"{path} is not an official PMatch state_dict "
                             "(no 'loftr.backbone.conv1.weight' tensor)")
        return cls.from_weights(parse_weights(obj, str(path), settings))

    @classmethod
    def from_pretrained(cls, name_or_path: str | Path | None = None, *,
                        official_settings: str | None = None) -> PMatch:
        """Shipped weights by name (``None`` = the default), or a local checkpoint file.

        Args:
            name_or_path: a shipped name, or a file: one of our checkpoints or an official
                release state_dict.
            official_settings: for an official file, the inference settings of
                :meth:`load_official` (default ``"megadepth"``); an error for our checkpoints,
                which carry their own.

        Returns:
            The model, on the CPU.
        """
        from ..weights import resolve_weights  # local import: keeps model/ free of package data

        return cls.from_weights(load_weights_file(resolve_weights(name_or_path), official_settings))

    def checkpoint_dict(self, metadata: dict[str, Any] | None = None) -> dict[str, Any]:
        """This model (config, weights, metadata) as a checkpoint dictionary of our format."""
        return make_checkpoint(config_to_dict(self.config), self.state_dict(), metadata)

    def save_checkpoint(self, path: str | Path, metadata: dict[str, Any] | None = None) -> Path:
        """Write this model (config, weights, metadata) in pmatch-sfm's checkpoint format."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(self.checkpoint_dict(metadata), path)
        return path

    def load_state_dict_strict(self, state: dict[str, torch.Tensor], source: str) -> None:
        """``load_state_dict(strict=True)`` with an error that lists every differing key."""
        check_state_dict(self.state_dict(), state, source)
        self.load_state_dict(state, strict=True)

    def official_state_dict(self) -> dict[str, torch.Tensor]:
        """The state_dict under the official release's tensor names."""
        return to_official_names(self.state_dict())

    def load_official_state_dict(self, state: dict[str, torch.Tensor], source: str = "state_dict") -> None:
        """Load a state_dict given under the official tensor names, strictly (this model's config stays)."""
        self.load_state_dict_strict(parse_weights(state, source).state_dict, source)

    @property
    def device(self) -> torch.device:
        """The device of the parameters."""
        return next(self.parameters()).device

    # ------------------------------------------------------------------ network
    def normalize(self, image: torch.Tensor) -> torch.Tensor:
        """ImageNet-normalised, channels-last copy of RGB images ``(B, 3, H, W)`` in ``[0, 1]``."""
        return normalize_image(image, self.mean, self.std)

    def encode(self, image: torch.Tensor) -> Pyramid:
        """Feature pyramid ``{1, 2, 4, 8}`` of RGB images ``(B, 3, H, W)`` in ``[0, 1]``.

        Stride 1 holds the ImageNet-normalised image itself; stride 8 holds the FPN feature
        before positional encoding and attention.
        """
        normalised = self.normalize(image)
        pyramid = self.encoder(normalised)
        pyramid[1] = normalised
        return pyramid

    def refine_step(self, scale: int, source: torch.Tensor, support: torch.Tensor, warp: torch.Tensor,
                    certainty: torch.Tensor, support_hw: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
        """One refiner update at ``scale``: ``warp += s * d / (4 * (W, H))``, certainty logits add.

        ``support_hw`` is the support image's size in pixels at the working resolution.
        """
        delta, displacement = self.refiners[str(scale)](source, support, warp)
        unit = displacement.new_tensor([support_hw[1], support_hw[0]]).view(1, 2, 1, 1)
        return warp + displacement * scale / (4 * unit), certainty + delta

    def decode(self, source: dict[int, torch.Tensor], support: dict[int, torch.Tensor],
               embedding: torch.Tensor) -> DenseDirection:
        """Decoder D then the refiners at strides 8, 4, 2, 1 for one direction.

        Args:
            source: the query's feature pyramid (``encode`` output, stride 8 replaced by the
                coarse feature concat[attention output, FPN feature]).
            support: the support's pyramid, likewise.
            embedding: ``(B, E, h, w)`` coarse embedding of the source stride-8 grid.
        """
        support_hw = tuple(support[1].shape[-2:])
        certainty, warp = self.global_matcher(source[8], embedding)
        warps, certainties = {}, {}
        for scale in SCALES:
            if scale != 8:
                size = source[scale].shape[-2:]
                warp = F.interpolate(warp, size=size, mode="bilinear", align_corners=False).detach()
                certainty = F.interpolate(certainty, size=size, mode="bilinear",
                                          align_corners=False).detach()
            warp, certainty = self.refine_step(scale, source[scale], support[scale], warp,
                                               certainty, support_hw)
            warps[scale], certainties[scale] = warp, certainty
        return DenseDirection(warps, certainties)

    def forward(self, image0: torch.Tensor, image1: torch.Tensor, symmetric: bool = False) -> PMatchOutput:
        """Dense matching of RGB batches in ``[0, 1]``.

        Args:
            image0: ``(B, 3, H0, W0)`` query images; sides multiples of 8.
            image1: ``(B, 3, H1, W1)`` support images; sides multiples of 8.
            symmetric: also predict image 1 -> image 0, as ``config.reverse_pass`` says (batched
                with the forward direction when both images have one size).

        Returns:
            The per-scale predictions of each direction and the stride-8 similarity.
        """
        for name, image in (("image0", image0), ("image1", image1)):
            if image.ndim != 4 or image.shape[1] != 3 or image.shape[2] % 8 or image.shape[3] % 8:
                raise ValueError(f"{name} must be (B, 3, H, W) with H, W multiples of 8, "
                                 f"got {tuple(image.shape)}")
        if image0.shape[0] != image1.shape[0]:
            raise ValueError(f"batch sizes differ: {image0.shape[0]} vs {image1.shape[0]}")
        if image0.shape == image1.shape:
            pyramid0, pyramid1 = _halves(self.encode(torch.cat([image0, image1])))
        else:
            pyramid0, pyramid1 = self.encode(image0), self.encode(image1)
        return self.forward_pyramids(pyramid0, pyramid1, symmetric)

    def forward_pyramids(self, pyramid0: Pyramid, pyramid1: Pyramid, symmetric: bool = False) -> PMatchOutput:
        """:meth:`forward` from the images' :meth:`encode` pyramids, which are not modified."""
        pyramid0, pyramid1 = dict(pyramid0), dict(pyramid1)
        same_size = pyramid0[1].shape == pyramid1[1].shape
        if not symmetric:
            direction, similarity = self._one_way(pyramid0, pyramid1)
            return PMatchOutput(direction, None, similarity)
        if self.config.reverse_pass == "swapped":
            return self._swapped_passes(pyramid0, pyramid1, same_size)
        return self._shared_pass(pyramid0, pyramid1, same_size)

    def _one_way(self, source: dict[int, torch.Tensor], support: dict[int, torch.Tensor]
                 ) -> tuple[DenseDirection, torch.Tensor]:
        """T, L, CFGM and the refiners with ``source`` as the query; the pyramids are not modified."""
        source, support = dict(source), dict(support)
        tokens_source, tokens_support = attend_and_stack(self.pmim_transformer, self.matching_transformer,
                                                         source, support)
        similarity = self.global_matcher.similarity(tokens_source, tokens_support)
        embedding, _ = self.global_matcher.embeddings(
            similarity, tuple(source[8].shape[-2:]), tuple(support[8].shape[-2:]), symmetric=False)
        return self.decode(source, support, embedding), similarity

    def _swapped_passes(self, pyramid0: dict[int, torch.Tensor], pyramid1: dict[int, torch.Tensor],
                        same_size: bool) -> PMatchOutput:
        """Both directions as two one-way passes (image 0, then image 1 as the query), as the release."""
        if not same_size:
            (forward, similarity), (backward, reverse) = (self._one_way(pyramid0, pyramid1),
                                                          self._one_way(pyramid1, pyramid0))
            return PMatchOutput(forward, backward, similarity, reverse)
        both, similarities = self._one_way(_cat_pyramids(pyramid0, pyramid1), _cat_pyramids(pyramid1, pyramid0))
        forward, backward = _split_direction(both)
        similarity, reverse = similarities.chunk(2)
        return PMatchOutput(forward, backward, similarity, reverse)

    def _shared_pass(self, pyramid0: dict[int, torch.Tensor], pyramid1: dict[int, torch.Tensor],
                     same_size: bool) -> PMatchOutput:
        """Both directions from one pass through L and one similarity, softmaxed along each axis."""
        t0, t1 = attend_and_stack(self.pmim_transformer, self.matching_transformer, pyramid0, pyramid1)
        similarity = self.global_matcher.similarity(t0, t1)
        emb01, emb10 = self.global_matcher.embeddings(
            similarity, tuple(pyramid0[8].shape[-2:]), tuple(pyramid1[8].shape[-2:]), symmetric=True)
        if same_size:
            both = self.decode(_cat_pyramids(pyramid0, pyramid1), _cat_pyramids(pyramid1, pyramid0),
                               torch.cat([emb01, emb10]))
            forward, backward = _split_direction(both)
        else:
            forward = self.decode(pyramid0, pyramid1, emb01)
            backward = self.decode(pyramid1, pyramid0, emb10)
        return PMatchOutput(forward, backward, similarity)

    # ------------------------------------------------------------------ inference API
    @torch.inference_mode()
    def encode_for_matching(self, image: image_io.ImageBatchLike, working_size: int | None = None) -> Pyramid:
        """The :meth:`encode` pyramid of images at the working resolution, as :meth:`match` computes it.

        It depends on one image only, so a caller that matches an image in several pairs can
        compute it once and pass it to :meth:`match` (``pyramids``) for each of them.

        Args:
            image: an image or a batch of one size (see :mod:`pmatch_sfm.images`).
            working_size: as for :meth:`match`.
        """
        batch = image_io.images_to_batch(image).to(self.device)
        with evaluation_mode(self):
            return self.encode(self._resize(batch, self._working_shape(working_size)))

    @torch.inference_mode()
    def match(self, image0: image_io.ImageBatchLike, image1: image_io.ImageBatchLike, *,
              symmetric: bool = True, working_size: int | None = None,
              upsample_size: int | None = None, pyramids: tuple[Pyramid, Pyramid] | None = None) -> MatchResult:
        """Dense matches of one pair or a batch of pairs.

        Args:
            image0: an image or a batch (see :mod:`pmatch_sfm.images`) of query images.
            image1: the support images, as many as ``image0``; images within a batch share one size.
            symmetric: also compute image 1 -> image 0.
            working_size: long side (pixels) the images are resized to, keeping the aspect ratio
                and rounding sides to multiples of 8; default ``config.fixed_working_size`` (both
                images stretched to it) where set, else ``config.working_size``.
            upsample_size: long side of a second pass that re-runs the stride-1 refiner on the
                images resized to it; ``0``: no pass. Default ``config.fixed_upsample_size`` where
                set, else ``config.upsample_size``, applied only where it is larger than the
                working size.
            pyramids: :meth:`encode_for_matching` of ``image0`` and ``image1`` at this
                ``working_size``, used instead of encoding them again (the result is the same).

        Returns:
            A :class:`MatchResult`; its pixel conversions refer to the ORIGINAL images.

        Example:
            >>> import cv2, numpy as np
            >>> model = PMatch.from_pretrained()  # the shipped weights, offline
            >>> noise = np.random.default_rng(0).random((30, 40, 3))
            >>> smooth = cv2.resize(noise, (200, 150), interpolation=cv2.INTER_CUBIC)
            >>> texture = (smooth.clip(0, 1) * 255).astype(np.uint8)
            >>> image0, image1 = texture[:, :160], texture[:, 16:176]  # image 1: image 0 moved 16 px left
            >>> result = model.match(image0, image1, working_size=160, upsample_size=0)
            >>> result.warp0to1.shape  # (pairs, working height, working width, xy)
            torch.Size([1, 152, 160, 2])
            >>> source, target = result.pixels("0to1")  # original-image pixels, COLMAP convention
            >>> confident = result.certainty0to1[0] > 0.5
            >>> shift = float((source[..., 0] - target[0, ..., 0])[confident].median())
            >>> 14 < shift < 18  # 16 px, the small weights' dense warp to about a pixel
            True
        """
        batch0 = image_io.images_to_batch(image0).to(self.device)
        batch1 = image_io.images_to_batch(image1).to(self.device)
        if batch0.shape[0] != batch1.shape[0]:
            raise ValueError(f"got {batch0.shape[0]} image0 but {batch1.shape[0]} image1: "
                             "pass one image1 per image0")
        if upsample_size is not None and upsample_size < 0:
            raise ValueError(f"upsample_size must be a positive long side or 0 for no pass, got {upsample_size}")
        size0, size1 = tuple(batch0.shape[-2:]), tuple(batch1.shape[-2:])
        with evaluation_mode(self):
            if pyramids is None:
                work0, work1 = self._resize_pair(batch0, batch1, self._working_shape(working_size))
                out = self(work0, work1, symmetric=symmetric)
            else:
                out = self.forward_pyramids(*pyramids, symmetric=symmetric)
            directions = [(out.forward.warps[1], out.forward.certainty_logits[1])]
            coarse = [out.forward.certainty_logits[8]]
            if symmetric:
                directions.append((out.backward.warps[1], out.backward.certainty_logits[1]))
                coarse.append(out.backward.certainty_logits[8])
            upsample_shape = self._upsample_shape(upsample_size, working_size)
            if upsample_shape is not None:
                directions = self._upsample_pass(batch0, batch1, directions, upsample_shape)
        dense = [self._to_result_layout(w, c, c8) for (w, c), c8 in zip(directions, coarse, strict=True)]
        backward = dense[1] if symmetric else (None, None)
        return MatchResult(dense[0][0], dense[0][1], backward[0], backward[1], size0, size1)

    def _working_shape(self, working_size: int | None) -> tuple[int, int] | int:
        """``(H, W)`` both images are stretched to, or the long side each is resized to."""
        if working_size is None and self.config.fixed_working_size is not None:
            return tuple(self.config.fixed_working_size)
        return self.config.working_size if working_size is None else working_size

    def _upsample_shape(self, upsample_size: int | None, working_size: int | None) -> tuple[int, int] | int | None:
        """Like :meth:`_working_shape` for the upsample pass; ``None``: no pass (see :meth:`match`)."""
        if upsample_size is not None:
            return upsample_size or None
        if self.config.fixed_upsample_size is not None:
            return tuple(self.config.fixed_upsample_size)
        default = self.config.upsample_size
        long_side = self.config.working_size if working_size is None else working_size
        return default if default is not None and default > long_side else None

    def _resize(self, batch: torch.Tensor, shape: tuple[int, int] | int) -> torch.Tensor:
        """``batch`` at ``shape``: a fixed ``(H, W)``, or a long side with the aspect ratio kept."""
        target = shape if isinstance(shape, tuple) else image_io.working_size(tuple(batch.shape[-2:]), shape)
        return image_io.resize(batch, target, self.config.resize_filter)

    def _resize_pair(self, batch0: torch.Tensor, batch1: torch.Tensor,
                     shape: tuple[int, int] | int) -> tuple[torch.Tensor, torch.Tensor]:
        """Both batches at ``shape`` (see :meth:`_resize`)."""
        return self._resize(batch0, shape), self._resize(batch1, shape)

    def _upsample_pass(self, batch0: torch.Tensor, batch1: torch.Tensor,
                       directions: list[tuple[torch.Tensor, torch.Tensor]],
                       shape: tuple[int, int] | int) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """Re-run the stride-1 refiner on the images at ``shape`` (see :meth:`_resize_pair`)."""
        norm0, norm1 = (self.normalize(b) for b in self._resize_pair(batch0, batch1, shape))
        pairs = ((norm0, norm1), (norm1, norm0))[:len(directions)]
        refined = []
        for (warp, certainty), (source, support) in zip(directions, pairs, strict=True):
            size = source.shape[-2:]
            warp = F.interpolate(warp, size=size, mode="bilinear", align_corners=False)
            certainty = F.interpolate(certainty, size=size, mode="bilinear", align_corners=False)
            refined.append(self.refine_step(1, source, support, warp, certainty,
                                            tuple(support.shape[-2:])))
        return refined

    def _to_result_layout(self, warp: torch.Tensor, logits: torch.Tensor,
                          coarse_logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B,2,h,w)`` warp and logits ``(B,1,h,w)`` -> ``(B,h,w,2)`` warp, ``(B,h,w)`` certainty.

        ``coarse_logits`` ``(B,1,h/8,w/8)`` are the stride-8 certainty logits; see
        ``config.coarse_certainty_factor`` and ``config.clamp_warp``.
        """
        factor = self.config.coarse_certainty_factor
        if factor:
            coarse = F.interpolate(coarse_logits, size=logits.shape[-2:], mode="bilinear", align_corners=False)
            logits = logits - factor * coarse * (coarse < 0)
        warp = warp.permute(0, 2, 3, 1).float()
        certainty = torch.sigmoid(logits[:, 0].float()) * inside_image(warp)
        return (warp.clamp(-1.0, 1.0) if self.config.clamp_warp else warp), certainty

    def sample(self, result: MatchResult, num: int = DEFAULT_NUM_MATCHES, **kwargs: Any) -> SparseMatches:
        """Spatially balanced sample of confident matches; see :func:`sampling.sample_matches`.

        Example:
            >>> import cv2, numpy as np
            >>> model = PMatch.from_pretrained()
            >>> noise = np.random.default_rng(0).random((30, 40, 3))
            >>> smooth = cv2.resize(noise, (200, 150), interpolation=cv2.INTER_CUBIC)
            >>> texture = (smooth.clip(0, 1) * 255).astype(np.uint8)
            >>> result = model.match(texture[:, :160], texture[:, 16:176], working_size=160, upsample_size=0)
            >>> matches = model.sample(result, 200, seed=0)  # the same seed gives the same matches
            >>> len(matches), matches.keypoints0.shape, matches.scores.shape
            (200, torch.Size([200, 2]), torch.Size([200]))
            >>> round(float((matches.keypoints0 - matches.keypoints1)[:, 0].median()))  # pixels
            16
        """
        return sample_matches(result, num, **kwargs)


def load_model(weights: str | None, device: str | None, official_settings: str | None = None) -> PMatch:
    """The matcher ready to run: shipped weights by name, or a checkpoint path, on a device, in eval mode.

    Args:
        weights: see :meth:`PMatch.from_pretrained` (``None``: the shipped default).
        device: a torch device (``None``: CUDA where available, else the CPU).
        official_settings: inference settings of an official checkpoint (``None``: its default).
    """
    model = PMatch.from_pretrained(weights, official_settings=official_settings)
    return model.to(resolve_device(device)).eval()
