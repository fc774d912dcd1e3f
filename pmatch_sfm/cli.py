"""The ``pmatch-sfm`` command line; each subcommand parses arguments and calls one function."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import signal
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from . import __version__
from .configuration import check_positive
from .errors import CommandFailure
from .log import configure_logging
from .matching.dense import DenseMatchingConfig
from .matching.propagation import PropagationConfig
from .matching.screening import ScreeningConfig
from .matching.selection import SelectionConfig
from .matching.subpixel import SubpixelConfig
from .model.checkpoint import CheckpointMismatchError
from .model.config import DEFAULT_OFFICIAL_SETTINGS, OFFICIAL_SETTINGS, PRESETS, get_preset
from .model.sampling import DEFAULT_MAX_CYCLE_ERROR, check_max_cycle_error
from .sfm.export import PAIRS_PER_IMAGE
from .sfm.image_set import CameraConfig
from .sfm.localize import RECALL_THRESHOLDS, LocalizeConfig, QueryResult, recall_thresholds_spelling
from .sfm.mapping import COLMAP_REFINED_INTRINSICS, INTRINSICS, MappingConfig
from .sfm.mapping_budget import MappingBudget
from .sfm.reconstruct import EXHAUSTIVE_LIMIT, PAIRING_METHODS, PairingConfig, ReconstructConfig
from .sfm.tracks import MergeConfig
from .storage import DiskFullError, check_output_folder, is_disk_full

Config = TypeVar("Config")


def default_of(cls: type, name: str) -> Any:
    """The default value of field ``name`` of the config dataclass ``cls`` (for help texts).

    Args:
        cls: a dataclass.
        name: one of its fields with a plain default.

    Returns:
        The default.
    """
    return next(f.default for f in dataclasses.fields(cls) if f.name == name)


def with_given(config: Config, **options: Any) -> Config:
    """``config`` with the fields the user gave on the command line replaced (``None``: not given).

    Args:
        config: the stage's config with its defaults.
        **options: field name -> the parsed option value, ``None`` where the option was not given.

    Returns:
        The config to run.
    """
    return dataclasses.replace(config, **{name: value for name, value in options.items() if value is not None})


def _add_model_arguments(p: argparse.ArgumentParser) -> None:
    """``--weights`` and ``--device``, shared by every command that runs PMatch."""
    p.add_argument("--weights", help="shipped weights name or checkpoint path (default: shipped default)")
    p.add_argument("--official-settings", choices=sorted(OFFICIAL_SETTINGS),
                   help="inference settings of one of the authors' checkpoints given as --weights "
                        f"(default: {DEFAULT_OFFICIAL_SETTINGS}; see docs/official-checkpoints.md)")
    p.add_argument("--device", help="torch device (default: cuda if available, else cpu)")


def parse_max_cycle_error(text: str) -> float | None:
    """Parses ``--max-cycle-error``: a positive number of pixels, or ``off`` (``None``)."""
    if text == "off":
        return None
    try:
        value = float(text)
        check_max_cycle_error(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number of pixels or 'off', got {text!r}") from None
    return value


def _add_cycle_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--max-cycle-error", type=parse_max_cycle_error, default=DEFAULT_MAX_CYCLE_ERROR,
                   help="forward-backward check: drop matches whose round trip through both warps misses by more "
                   f"than this many pixels of the matching grid (the upsample pass's, if any), or 'off' "
                   f"(default {DEFAULT_MAX_CYCLE_ERROR})")


def _parse_colon_fields(text: str, max_fields: int, build: Callable[[list[str]], Config],
                        expected: str) -> Config | None:
    """``None`` for ``off``; otherwise ``build`` of the ``:``-separated fields of ``text``.

    Too many fields, or a ``ValueError`` of ``build``, is an ``ArgumentTypeError`` that says what
    was ``expected``.
    """
    if text == "off":
        return None
    fields = text.split(":")
    try:
        if len(fields) > max_fields:
            raise ValueError("too many fields")
        return build(fields)
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected {expected} or 'off', got {text!r} ({error})") from None


def parse_subpixel(text: str) -> SubpixelConfig | None:
    """Parses ``--subpixel``: ``RADIUS[:SIGMA[:DISCARD_BELOW]]`` or ``off`` (``None``).

    The radius and sigma are in pixels, the discard threshold a patch correlation.
    """
    def build(fields: list[str]) -> SubpixelConfig:
        options = {"radius": int(fields[0])}
        if len(fields) > 1 and fields[1]:
            options["sigma"] = float(fields[1])
        if len(fields) > 2:
            options["discard_below"] = float(fields[2])
        return SubpixelConfig(**options)
    return _parse_colon_fields(text, 3, build, "RADIUS, RADIUS:SIGMA, RADIUS:SIGMA:DISCARD_BELOW")


def subpixel_spelling(config: SubpixelConfig | None) -> str:
    """The ``--subpixel`` spelling of ``config``.

    It is the inverse of :func:`parse_subpixel` for the parameters that one sets.
    """
    if config is None:
        return "off"
    spelling = f"{config.radius}:{config.sigma}"
    return spelling if config.discard_below is None else f"{spelling}:{config.discard_below}"


def _add_subpixel_argument(p: argparse.ArgumentParser) -> None:
    default = SubpixelConfig()
    p.add_argument("--subpixel", type=parse_subpixel, default=default, metavar="RADIUS[:SIGMA[:DISCARD]]|off",
                   help="photometric sub-pixel refinement of the sampled matches: patch half side and smoothing "
                   "in image pixels, and optionally the patch correlation below which a match is dropped "
                   f"(e.g. 5:0.7:0.8), or 'off' (default {default.radius}:{default.sigma}, nothing dropped)")


def parse_propagation(text: str) -> PropagationConfig | None:
    """Parses ``--propagation``: ``DISTANCES[:MARGIN[:MIN_CORRELATION[:FINALISTS]]]`` or ``off`` (``None``).

    ``DISTANCES`` is a comma-separated list of ring radii in pixels, ``MARGIN`` and
    ``MIN_CORRELATION`` patch correlations, ``FINALISTS`` a count or ``all`` (e.g.
    ``4,8,12,16,24:0.05:0.8:2``).
    """
    def build(fields: list[str]) -> PropagationConfig:
        options: dict = {"distances": tuple(float(d) for d in fields[0].split(","))}
        for name, value in zip(("margin", "min_correlation"), fields[1:3], strict=False):
            options[name] = float(value)
        if len(fields) == 4:
            options["finalists"] = None if fields[3] == "all" else int(fields[3])
        return PropagationConfig(**options)
    return _parse_colon_fields(text, 4, build,
                               "DISTANCES[:MARGIN[:MIN_CORRELATION[:FINALISTS]]] (e.g. 4,8,12:0.05:0.8:2)")


def propagation_spelling(config: PropagationConfig | None) -> str:
    """The ``--propagation`` spelling of ``config``.

    It is the inverse of :func:`parse_propagation` for the parameters that one sets.
    """
    if config is None:
        return "off"
    spelling = ",".join(f"{d:g}" for d in config.distances) + f":{config.margin:g}:{config.min_correlation:g}"
    if config.finalists != PropagationConfig.finalists:
        spelling += f":{'all' if config.finalists is None else config.finalists}"
    return spelling


def _add_propagation_argument(p: argparse.ArgumentParser) -> None:
    default = PropagationConfig()
    p.add_argument("--propagation", type=parse_propagation, default=default,
                   metavar="DISTANCES[:MARGIN[:MIN_CORRELATION[:FINALISTS]]]|off",
                   help="sampled matches take the warp of a neighbour on rings of these radii (pixels) when "
                   "its patch correlates MARGIN better and at least MIN_CORRELATION, which mends depth edges; "
                   "with FINALISTS, only that many candidates per match, the best on a sparse patch, are scored "
                   "on the whole patch (faster, less accurate; 'all': every candidate); or 'off' "
                   f"(default {propagation_spelling(default)})")


def parse_selection(text: str) -> SelectionConfig | None:
    """Parses ``--selection``: ``OVERSAMPLE[:BINS]`` or ``off`` (``None``).

    ``OVERSAMPLE`` is the number of matches sampled per match kept, ``BINS`` the cells per side of
    image 0 within which they are ranked (e.g. ``2:8``).
    """
    def build(fields: list[str]) -> SelectionConfig:
        options: dict = {"oversample": float(fields[0])}
        if len(fields) > 1:
            options["bins"] = int(fields[1])
        return SelectionConfig(**options)
    return _parse_colon_fields(text, 2, build, "OVERSAMPLE or OVERSAMPLE:BINS (e.g. 2:8)")


def selection_spelling(config: SelectionConfig | None) -> str:
    """The ``--selection`` spelling of ``config``.

    It is the inverse of :func:`parse_selection` for the parameters that one sets.
    """
    return "off" if config is None else f"{config.oversample:g}:{config.bins}"


def _add_selection_argument(p: argparse.ArgumentParser) -> None:
    default = SelectionConfig()
    p.add_argument("--selection", type=parse_selection, default=default, metavar="OVERSAMPLE[:BINS]|off",
                   help="sample OVERSAMPLE times the matches wanted and keep, in each of BINS x BINS cells of "
                   "image 0, those whose patches correlate best; or 'off' "
                   f"(default {selection_spelling(default)})")


def _add_num_matches_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--num-matches", type=int,
                   help=f"matches kept per pair (default {default_of(DenseMatchingConfig, 'num_matches')})")


def _add_feature_cache_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument("--feature-cache-mb", type=float, metavar="MB",
                   help="memory for the encoder features of recently matched images, reused by their other "
                   f"pairs; 0 for none (default {default_of(DenseMatchingConfig, 'feature_cache_mb'):g})")


def _add_upsample_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--upsample-size", type=int,
                        help="long side of an extra stride-1 refinement pass after matching, 0 for none "
                        "(default: the model's, when larger than the working size)")


def _add_match(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("match", help="dense matching of one image pair, with pictures",
                              description="Match IMAGE0 with IMAGE1: writes matches.h5, "
                              "matches.png, certainty.png, warped.png and summary.json.")
    p.add_argument("image0", type=Path)
    p.add_argument("image1", type=Path)
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    p.add_argument("--num", type=int,
                   help=f"number of matches kept (default {default_of(DenseMatchingConfig, 'num_matches')})")
    p.add_argument("--threshold", type=float,
                   help=f"minimum certainty (default {default_of(DenseMatchingConfig, 'threshold')})")
    _add_cycle_argument(p)
    p.add_argument("--working-size", type=int, help="long side of the working resolution (default: the model's)")
    _add_upsample_argument(p)
    _add_propagation_argument(p)
    _add_subpixel_argument(p)
    _add_selection_argument(p)
    _add_model_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="sampling seed")
    p.add_argument("--homography", type=Path,
                   help="ground-truth 3x3 homography (text) from IMAGE0 to IMAGE1 pixels, to report accuracy")
    p.set_defaults(run=_run_match)


def _run_match(args: argparse.Namespace) -> int:
    from .matching.pair import check_pair_output, match_pair
    from .model.pmatch import load_model

    check_pair_output(args.output, args.image0, args.image1, args.homography)  # before the weights load
    check_output_folder(args.output)
    model = load_model(args.weights, args.device, args.official_settings)
    config = with_given(DenseMatchingConfig(max_cycle_error=args.max_cycle_error, propagation=args.propagation,
                                            subpixel=args.subpixel, selection=args.selection),
                        num_matches=args.num, threshold=args.threshold, working_size=args.working_size,
                        upsample_size=args.upsample_size)
    summary = match_pair(args.image0, args.image1, args.output, model, config, seed=args.seed,
                         homography=args.homography)
    print(f"{summary.num_matches} matches (mean certainty {summary.mean_certainty:.2f}) "
          f"in {summary.seconds:.2f} s -> {summary.matches}")
    if summary.homography_median_error is not None:
        within = ", ".join(f"{v:.1f}% {k}" for k, v in summary.homography_precision.items())
        print(f"  against the ground-truth homography: median error "
              f"{summary.homography_median_error:.2f} px; {within}")
    elif summary.homography_precision is not None:
        print("  against the ground-truth homography: no match to score")
    for picture in summary.pictures:
        print(f"  picture: {picture}")
    return 0


def _add_reconstruct(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("reconstruct", help="COLMAP sparse model of a folder of photos",
                              description="Images -> pairs -> PMatch matches -> merged tracks -> COLMAP database "
                              "-> mapping. Rerunning with the same output folder resumes.")
    p.add_argument("images", type=Path, help="folder of images (searched recursively)")
    p.add_argument("-o", "--output", type=Path, required=True, help="run folder")
    p.add_argument("--max-image-pixels", type=positive_int, metavar="PIXELS",
                   help="images with more pixels, read from the file's header before decoding, are skipped "
                   f"(default {default_of(ReconstructConfig, 'max_image_pixels'):,})")
    p.add_argument("--matcher", choices=("pmatch", "sift"),
                   help=f"pmatch or COLMAP's SIFT as a baseline through the same stages "
                   f"(default {default_of(ReconstructConfig, 'matcher')})")
    _add_model_arguments(p)
    p.add_argument("--pairs",
                   help=f"auto (exhaustive up to {EXHAUSTIVE_LIMIT} images, else retrieval), exhaustive, sequential, "
                   "retrieval, or a pairs file (one 'name0 name1' per line; tab-separated where a name has "
                   f"spaces) (default {default_of(PairingConfig, 'method')})")
    p.add_argument("--window", type=int,
                   help=f"sequential pairing: frames apart (default {default_of(PairingConfig, 'window')})")
    p.add_argument("--loop-closure", type=int, help="sequential pairing: extra far pairs per frame "
                   f"(default {default_of(PairingConfig, 'loop_closure')})")
    p.add_argument("--top-k", type=int,
                   help=f"retrieval pairing: neighbours per image (default {default_of(PairingConfig, 'top_k')})")
    p.add_argument("--screen-pairs", action="store_true",
                   help="first match every pair at a low resolution and drop those without a consistent epipolar "
                   f"geometry ({default_of(ScreeningConfig, 'working_size')} px, "
                   f"{default_of(ScreeningConfig, 'min_inliers')} inliers; default: off)")
    p.add_argument("--screen-min-inliers", type=int, help="screening: epipolar inliers a pair needs "
                   f"(default {default_of(ScreeningConfig, 'min_inliers')}; implies --screen-pairs)")
    _add_num_matches_argument(p)
    p.add_argument("--threshold", type=float,
                   help=f"minimum certainty of a match (default {default_of(DenseMatchingConfig, 'threshold')})")
    _add_cycle_argument(p)
    p.add_argument("--working-size", type=int, help="long side of the matching resolution (default: the model's)")
    _add_upsample_argument(p)
    _add_propagation_argument(p)
    _add_subpixel_argument(p)
    _add_selection_argument(p)
    p.add_argument("--batch-size", type=int,
                   help=f"pairs per forward pass (default {default_of(DenseMatchingConfig, 'batch_size')})")
    _add_feature_cache_argument(p)
    p.add_argument("--cell-size", type=float,
                   help=f"keypoint merging cell in pixels (default {default_of(MergeConfig, 'cell_size')})")
    p.add_argument("--radius", type=float,
                   help=f"re-assignment radius in pixels (default {default_of(MergeConfig, 'radius')})")
    p.add_argument("--max-keypoints", type=int,
                   help=f"keypoints per image at most (default {default_of(MergeConfig, 'max_keypoints')})")
    p.add_argument("--adjust-keypoints", action=argparse.BooleanOptionalAction, default=True,
                   help="move merged keypoints to agree with each pair's local warp (default: on)")
    p.add_argument("--camera-mode", choices=("auto", "single", "per-folder", "per-image"),
                   help="auto: one camera per group of images with the same size and EXIF focal length "
                   f"(or none); per-image is COLMAP's own default (default {default_of(CameraConfig, 'mode')})")
    p.add_argument("--camera-model",
                   help=f"COLMAP camera model (default {default_of(CameraConfig, 'model')})")
    p.add_argument("--camera-params", help="known intrinsics, comma-separated, in the model's order")
    p.add_argument("--ransac-max-error", type=float, help="verification inlier threshold, px "
                   f"(default {default_of(ReconstructConfig, 'ransac_max_error')})")
    p.add_argument("--min-inlier-share", type=float, metavar="SHARE",
                   help="with PMatch, a pair needs this share of --num-matches as verified inliers, so that "
                   "unrelated images, which get a few dozen chance inliers, are not paired "
                   f"(default {default_of(ReconstructConfig, 'min_inlier_share')}; 0: only the "
                   f"{default_of(ReconstructConfig, 'min_inliers')} inliers every pair needs)")
    p.add_argument("--mapper", choices=("incremental", "global", "hierarchical"),
                   help=f"(default {default_of(MappingConfig, 'mapper')})")
    p.add_argument("--mapping-budget", type=_budget, metavar="PER_IMAGE|off",
                   help="keypoints per image, the strongest and well spread, whose matches the mapper registers "
                   "the images with; every other match is triangulated afterwards with the poses fixed; "
                   f"'off': the mapper sees every match (default {default_of(MappingBudget, 'per_image')})")
    p.add_argument("--max-reprojection-error", type=float, metavar="PX",
                   help="observations farther than this from their point's projection are filtered out while "
                   f"mapping (default {default_of(MappingConfig, 'max_reprojection_error')}; COLMAP's is 4)")
    p.add_argument("--final-adjustment", action=argparse.BooleanOptionalAction, default=None,
                   help="after the triangulation pass, refine poses, intrinsics and points together in one robust "
                   f"global bundle adjustment (default: {'on' if MappingConfig().final_adjustment else 'off'})")
    p.add_argument("--refine-intrinsics", type=parse_refine_intrinsics, metavar="GROUPS|all|none",
                   help=f"comma-separated intrinsics the adjustments refine, of {', '.join(INTRINSICS)} "
                   "(default: none when --camera-params are given, else "
                   f"{','.join(COLMAP_REFINED_INTRINSICS)} as COLMAP does)")
    p.add_argument("--ground-truth", type=Path, help="COLMAP model of the true cameras, to report pose errors")
    p.add_argument("--overwrite", action="store_true", help="recompute every stage, matches included")
    p.set_defaults(run=_run_reconstruct)


def parse_refine_intrinsics(text: str) -> tuple[str, ...]:
    """Parses ``--refine-intrinsics``: groups of :data:`~pmatch_sfm.sfm.mapping.INTRINSICS`, ``all`` or ``none``.

    Args:
        text: comma-separated group names (e.g. ``focal,extra``), ``all`` or ``none``.

    Returns:
        The groups, ``()`` for ``none``.
    """
    if text in ("all", "none"):
        return INTRINSICS if text == "all" else ()
    groups = tuple(g.strip() for g in text.split(","))
    unknown = [g for g in groups if g not in INTRINSICS]
    if unknown:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of {', '.join(INTRINSICS)}, "
                                         f"or 'all' or 'none', got {text!r}")
    return groups


def _budget(text: str) -> MappingBudget | str:
    """``--mapping-budget``: a per-image count or ``off`` (kept as the string, see :func:`reconstruct_config`)."""
    if text == "off":
        return text
    try:
        return MappingBudget(per_image=int(text))
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"expected a positive number of keypoints per image or 'off', "
                                         f"got {text!r}") from error


def reconstruct_config(args: argparse.Namespace) -> ReconstructConfig:
    """The :class:`ReconstructConfig` of parsed ``reconstruct`` options: the defaults, with what was given.

    Args:
        args: ``reconstruct``'s parsed command line.

    Returns:
        The config to run.
    """
    file_given = args.pairs is not None and args.pairs not in PAIRING_METHODS
    pairing = with_given(PairingConfig(), method=None if file_given else args.pairs,
                         pairs_file=args.pairs if file_given else None, window=args.window,
                         loop_closure=args.loop_closure, top_k=args.top_k)
    if args.screen_pairs or args.screen_min_inliers is not None:
        pairing = dataclasses.replace(pairing, screening=with_given(ScreeningConfig(),
                                                                     min_inliers=args.screen_min_inliers))
    merge = with_given(MergeConfig(), cell_size=args.cell_size, radius=args.radius, max_keypoints=args.max_keypoints)
    if not args.adjust_keypoints:
        merge = dataclasses.replace(merge, adjustment=None)
    defaults = ReconstructConfig()
    mapping = with_given(defaults.mapping, mapper=args.mapper, final_adjustment=args.final_adjustment,
                         max_reprojection_error=args.max_reprojection_error, refine_intrinsics=args.refine_intrinsics)
    if args.mapping_budget is not None:
        mapping = dataclasses.replace(mapping, budget=None if args.mapping_budget == "off" else args.mapping_budget)
    return with_given(
        defaults, matcher=args.matcher, weights=args.weights, official_settings=args.official_settings,
        device=args.device, ransac_max_error=args.ransac_max_error, min_inlier_share=args.min_inlier_share,
        max_image_pixels=args.max_image_pixels,
        camera=with_given(defaults.camera, mode=args.camera_mode, model=args.camera_model, params=args.camera_params),
        pairing=pairing, merge=merge, mapping=mapping,
        # --max-cycle-error, --propagation, --subpixel and --selection always have a value: 'off' is None.
        matching=with_given(dataclasses.replace(defaults.matching, max_cycle_error=args.max_cycle_error,
                                                propagation=args.propagation, subpixel=args.subpixel,
                                                selection=args.selection),
                            num_matches=args.num_matches, threshold=args.threshold, working_size=args.working_size,
                            upsample_size=args.upsample_size, batch_size=args.batch_size,
                            feature_cache_mb=args.feature_cache_mb))


def _run_reconstruct(args: argparse.Namespace) -> int:
    from .sfm.reconstruct import ReconstructionError, reconstruct

    config = reconstruct_config(args)
    try:
        summary = reconstruct(args.images, args.output, config, ground_truth=args.ground_truth,
                              overwrite=args.overwrite)
    except ReconstructionError as error:
        print(f"pmatch-sfm reconstruct: {error}", file=sys.stderr)
        return 1
    if "rank" in summary:
        return 0
    models = args.output / "sparse" / ("0" if len(summary["models"]) == 1 else "")
    print(f"{registration_line(summary)}, {summary['points']} points, "
          f"mean track length {summary['mean_track_length']:.2f}, mean reprojection error "
          f"{summary['mean_reprojection_error']:.2f} px -> {models}")
    if "ground_truth" in summary:
        truth = summary["ground_truth"]
        print(f"  against the ground truth: median rotation error {truth['median_rotation_error_deg']:.3f} deg, "
              f"pose AUC@5/10/20 {truth['auc@5']:.1f}/{truth['auc@10']:.1f}/{truth['auc@20']:.1f}")
    print("  " + intrinsics_line(summary["intrinsics"]))
    print("  seconds per stage: " + ", ".join(f"{k} {v:.1f}" for k, v in summary["seconds"].items()))
    print(f"  summary: {args.output / 'summary.json'}")
    return 0


def registration_line(summary: dict[str, Any]) -> str:
    """How many images every model together registered, and in how many models (when more than one).

    Args:
        summary: a run's ``summary.json``.

    Returns:
        E.g. ``6/6 images registered in 2 models (3 + 3; the largest is sparse/0)``.
    """
    line = f"{summary['registered_images']}/{summary['images']} images registered"
    if len(summary["models"]) == 1:
        return line
    sizes = " + ".join(str(m["registered_images"]) for m in summary["models"])
    return f"{line} in {len(summary['models'])} models ({sizes}; the largest is sparse/0)"


def intrinsics_line(intrinsics: dict[str, Any]) -> str:
    """The summary line that says which intrinsics were given, refined and held fixed.

    Args:
        intrinsics: the ``intrinsics`` entry of ``summary.json``.

    Returns:
        One line, e.g. ``intrinsics: given, held fixed``.
    """
    origin = "given" if intrinsics["given"] else "initialised from EXIF or the image size"
    if not intrinsics["refined"]:
        return f"intrinsics: {origin}, held fixed"
    fixed = f", {', '.join(intrinsics['fixed'])} fixed" if intrinsics["fixed"] else ""
    return f"intrinsics: {origin}; refined: {', '.join(intrinsics['refined'])}{fixed}"


def positive_int(text: str) -> int:
    """Parses a whole number of at least 1 (an ``argparse`` type)."""
    try:
        value = int(text)
        if value < 1:
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number of at least 1, got {text!r}") from None
    return value


def positive_float(text: str) -> float:
    """Parses a finite positive number (an ``argparse`` type); NaN and infinity are refused."""
    try:
        value = float(text)
        check_positive("the value", value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a finite positive number, got {text!r}") from None
    return value


def _add_localize(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("localize", help="camera poses of new photos against a COLMAP model",
                              description="Retrieve model images per query, match densely, tie the matches to "
                              "the model's 3-D points and estimate each query's pose (LO-RANSAC + refinement).")
    p.add_argument("--model", type=Path, required=True, help="COLMAP model folder (e.g. out/sparse/0)")
    p.add_argument("--images", type=Path, required=True, help="folder of the model's images")
    p.add_argument("--queries", type=Path, required=True, help="folder of query images (searched recursively)")
    p.add_argument("-o", "--output", type=Path, required=True, help="poses file (name qw qx qy qz tx ty tz)")
    p.add_argument("--intrinsics", type=Path, help="query cameras: lines 'name MODEL W H params...' (hloc format)")
    p.add_argument("--camera", help="one camera for every query: 'MODEL W H params...' (default: from EXIF; "
                   "without an EXIF focal length, the focal length and distortion are estimated with the pose)")
    p.add_argument("--top-k", type=positive_int,
                   help=f"model images retrieved per query (default {default_of(LocalizeConfig, 'top_k')})")
    p.add_argument("--radius", type=positive_float, help="px between a match and a model keypoint "
                   f"(default {default_of(LocalizeConfig, 'match_radius')})")
    _add_num_matches_argument(p)
    _add_feature_cache_argument(p)
    p.add_argument("--covisibility-clustering", action="store_true", help="one pose per co-visible group, best kept")
    p.add_argument("--register", type=Path, help="write a copy of the model with the localized queries added")
    p.add_argument("--ground-truth", type=Path, help="true query poses (same format) to print recall and errors")
    p.add_argument("--thresholds",
                   help=f"recall thresholds 'metres,degrees ...' (default '{recall_thresholds_spelling()}')")
    _add_model_arguments(p)
    p.set_defaults(run=_run_localize)


def _run_localize(args: argparse.Namespace) -> int:
    from .sfm.localize import localize_queries, parse_recall_thresholds

    thresholds = RECALL_THRESHOLDS if args.thresholds is None else parse_recall_thresholds(args.thresholds)
    matching = with_given(DenseMatchingConfig(), num_matches=args.num_matches, feature_cache_mb=args.feature_cache_mb)
    config = with_given(LocalizeConfig(covisibility_clustering=args.covisibility_clustering),
                        top_k=args.top_k, match_radius=args.radius)

    def report(results: list[QueryResult]) -> None:
        print(localization_line(results, args.output))
    run = localize_queries(args.model, args.images, args.queries, args.output, config, matching,
                           weights=args.weights, device=args.device, official_settings=args.official_settings,
                           intrinsics=args.intrinsics, camera=args.camera, register=args.register,
                           ground_truth=args.ground_truth, thresholds=thresholds, on_localized=report)
    if run.registered:
        print(f"  model with the queries: {run.registered}")
    if run.metrics is not None:
        print("  " + ", ".join(f"{k} {v:.3g}" for k, v in run.metrics.items()))
    return 0 if run.localized else 1


def localization_line(results: list[QueryResult], output: Path) -> str:
    """The summary line of ``localize``: how many queries have a pose, and how many had no known focal length.

    Args:
        results: one per query.
        output: the poses file written.

    Returns:
        One line, e.g. ``2/3 queries localized (1 with estimated intrinsics: no focal length given or in EXIF)
        -> out/poses.txt (log: out/poses.json)``.
    """
    localized = sum(r.qvec is not None for r in results)
    estimated = sum(r.intrinsics == "estimated" for r in results)
    note = f" ({estimated} with estimated intrinsics: no focal length given or in EXIF)" if estimated else ""
    return f"{localized}/{len(results)} queries localized{note} -> {output} (log: {output.with_suffix('.json')})"


def _add_export(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("export-mvs", help="undistorted dense workspace, dense correspondences and a PLY",
                              description="Write an undistorted COLMAP workspace (for patch-match stereo or "
                              "OpenMVS), a coloured PLY of the sparse points, and PMatch's dense "
                              "correspondences for each image's best partners.")
    p.add_argument("source", type=Path, metavar="RUN",
                   help="a reconstruct run folder (its sparse/0 is used) or a COLMAP model folder")
    p.add_argument("-o", "--output", type=Path, required=True, help="workspace folder")
    p.add_argument("--images", type=Path, help="the model's images (default: the run's images from summary.json)")
    p.add_argument("--pairs-per-image", type=int,
                   help=f"dense partners per image (default {PAIRS_PER_IMAGE}; 0: none)")
    _add_model_arguments(p)
    p.set_defaults(run=_run_export)


def _run_export(args: argparse.Namespace) -> int:
    from .sfm.export import export_workspace

    pairs_per_image = PAIRS_PER_IMAGE if args.pairs_per_image is None else args.pairs_per_image
    summary = export_workspace(args.source, args.output, args.images, pairs_per_image=pairs_per_image,
                               weights=args.weights, device=args.device, official_settings=args.official_settings)
    print(f"workspace for {summary['images']} images -> {args.output} (PLY: {summary['ply']})")
    if "dense_pairs" in summary:
        print(f"  dense correspondences of {summary['dense_pairs']} pairs: {summary['dense_correspondences']}")
    return 0


def _add_schedule_arguments(p: argparse.ArgumentParser, stage: str) -> None:
    p.add_argument("--run-dir", type=Path, required=True, help="run folder (checkpoints and log.jsonl); resumed")
    p.add_argument("--config", help=f"shipped preset (cpu-small, gpu, paper: presets/{stage}-*.json) or a JSON "
                   "file; the options below override it")
    p.add_argument("--preset", help=f"architecture of a fresh model ({', '.join(PRESETS)})")
    p.add_argument("--steps", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--image-size", type=int, nargs=2, metavar=("H", "W"), help="training resolution")
    p.add_argument("--scene-fraction", type=float, help="share of rendered 3-D scene pairs among synthetic ones")
    p.add_argument("--real-data",
                   help="real pairs to mix in: megadepth:ROOT:INFO[,INFO], scannet:ROOT:INDEX:INTRINSICS, "
                        "colmap:MODEL:IMAGES[:DEPTHS] or (pretrain) pairs:PAIRS_TXT:IMAGES")
    p.add_argument("--real-fraction", type=float, help="share of real pairs")
    p.add_argument("--validate-every", type=int)
    p.add_argument("--checkpoint-every", type=int)
    p.add_argument("--workers", type=int, help="data-loading processes")
    p.add_argument("--weight-average-decay", type=float,
                   help="also validate an exponential moving average of the weights with this decay (0: none)")
    p.add_argument("--device", help="torch device (default: cuda if available, else cpu)")
    p.add_argument("--max-minutes", type=float, help="checkpoint and stop after this many minutes")


def _stage_config(cls: type, stage: str, args: argparse.Namespace):
    """The preset or file config of ``--config`` with the explicitly given options applied."""
    import dataclasses

    from .training.loop import load_stage_config

    config = load_stage_config(cls, stage, args.config)
    changes = {name: getattr(args, name) for name in
               ("preset", "steps", "batch_size", "lr", "scene_fraction", "real_data", "real_fraction",
                "validate_every", "checkpoint_every", "workers", "weight_average_decay")
               if getattr(args, name) is not None}
    return _with_image_size(dataclasses.replace(config, **changes), args.image_size)


def _with_image_size(config: Any, image_size: list[int] | None) -> Any:
    """``config`` with the training (and validation) resolution ``image_size`` (H, W), if given."""
    import dataclasses

    if not image_size:
        return config
    return dataclasses.replace(config, homography=dataclasses.replace(config.homography, image_size=tuple(image_size)))


def _add_train(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train", help="train PMatch: pMIM pretraining, transfer, finetuning")
    stages = p.add_subparsers(dest="stage", required=True)
    f = stages.add_parser("finetune", help="finetune with the paper's losses on synthetic pairs",
                          description="Finetune PMatch with the paper's losses on synthetic homography and "
                          "rendered-scene pairs. Re-running with the same folder resumes from its last.pth.")
    _add_schedule_arguments(f, "finetune")
    f.add_argument("--init", type=Path, help="pmatch-sfm checkpoint to start from (e.g. from `train transfer`)")
    f.add_argument("--train-only", nargs="+", metavar="MODULE",
                   help="train only these submodules (e.g. refiners, refiners.2); the rest keeps its weights "
                        "and BatchNorm statistics")
    f.add_argument("--keep-batchnorm-statistics", action="store_true",
                   help="keep the running statistics of every BatchNorm layer, trained ones too (only weights learn)")
    f.set_defaults(run=_run_finetune)
    pre = stages.add_parser("pretrain", help="paired masked image modelling (pMIM)",
                            description="pMIM pretraining on synthetic pairs (their ground truth is unused). "
                            "Re-running with the same folder resumes.")
    _add_schedule_arguments(pre, "pretrain")
    pre.set_defaults(run=_run_pretrain)
    t = stages.add_parser("transfer", help="initialise a matcher from a pMIM checkpoint",
                          description="Write a matcher checkpoint initialised from a pMIM best.pth/last.pth.")
    t.add_argument("pmim", type=Path, help="pMIM checkpoint")
    t.add_argument("-o", "--output", type=Path, required=True, help="matcher checkpoint to write")
    t.add_argument("--encoder-only", action="store_true",
                   help="transfer encoder and transformers only (not the stride-8/4 refiners)")
    t.set_defaults(run=_run_transfer)
    w = stages.add_parser("widen", help="grow weights into a layout with more correlation windows",
                          description="Write a checkpoint of the refiner layout --preset (e.g. small-corr2) that "
                          "computes the same matches as WEIGHTS: the new channels start without effect and "
                          "train from there with `train finetune --init`.")
    w.add_argument("weights", help="shipped weights name or checkpoint (a trainer's last.pth: its trained weights)")
    w.add_argument("--preset", required=True, help=f"the layout to grow into ({', '.join(PRESETS)})")
    w.add_argument("-o", "--output", type=Path, required=True, help="checkpoint to write")
    w.set_defaults(run=_run_widen)
    v = stages.add_parser("validate", help="dense PCK of weights on a finetuning config's validation pairs",
                          description="Dense PCK@1/3/5 px and end-point error of weights on the fixed "
                          "validation pairs that `train finetune` validates on, at the config's image size "
                          "(one JSON line per weights).")
    v.add_argument("weights", nargs="+",
                   help="shipped weights name or checkpoint (a trainer's last.pth: its trained weights)")
    v.add_argument("--config", help="finetuning preset or JSON file whose validation pairs to use (default: "
                                    "the config each checkpoint was trained with)")
    v.add_argument("--image-size", type=int, nargs=2, metavar=("H", "W"), help="validate at this size instead")
    v.add_argument("--device", help="torch device (default: cuda if available, else cpu)")
    v.set_defaults(run=_run_validate)


def _report_best(best: Path) -> None:
    """Name a run's ``best.pth``, or say that none exists yet (stopped before its first validation)."""
    if best.is_file():
        print(f"best checkpoint: {best}")
    else:
        print(f"no best checkpoint yet: the run stopped before its first validation; "
              f"run the same command again to resume from {best.with_name('last.pth')}")


def _run_finetune(args: argparse.Namespace) -> int:
    from .training.finetune import FinetuneConfig, finetune

    check_output_folder(args.run_dir, "--run-dir")  # before the training data is made
    config = _stage_config(FinetuneConfig, "finetune", args)
    if args.train_only:
        config = dataclasses.replace(config, trainable=tuple(args.train_only))
    if args.keep_batchnorm_statistics:
        config = dataclasses.replace(config, batchnorm_statistics=False)
    _report_best(finetune(args.run_dir, config, init=args.init, device=args.device, max_minutes=args.max_minutes))
    return 0


def _run_pretrain(args: argparse.Namespace) -> int:
    from .training.pmim import PretrainConfig, pretrain

    check_output_folder(args.run_dir, "--run-dir")  # before the training data is made
    config = _stage_config(PretrainConfig, "pretrain", args)
    _report_best(pretrain(args.run_dir, config, device=args.device, max_minutes=args.max_minutes))
    return 0


def _run_transfer(args: argparse.Namespace) -> int:
    from .model.checkpoint import read_checkpoint
    from .training.pmim import load_pmim, transfer_to_matcher

    state = read_checkpoint(args.pmim)
    matcher = transfer_to_matcher(load_pmim(state.get("model", state)), include_refiners=not args.encoder_only)
    matcher.save_checkpoint(args.output, metadata={"transferred_from": str(args.pmim),
                                                   "include_refiners": not args.encoder_only})
    print(f"matcher initialised from {args.pmim} -> {args.output}")
    return 0


def _run_widen(args: argparse.Namespace) -> int:
    from .model.widening import widen
    from .training.finetune import load_matcher
    from .weights import resolve_weights

    target = get_preset(args.preset)
    wide = widen(load_matcher(resolve_weights(args.weights)), target)
    wide.save_checkpoint(args.output, metadata={**wide.metadata, "widened_into": args.preset})
    print(f"{args.weights} grown into {args.preset} -> {args.output}")
    return 0


def _run_validate(args: argparse.Namespace) -> int:
    from .devices import resolve_device
    from .strict_json import json_text
    from .training.finetune import FinetuneConfig, load_matcher, stored_finetune_config, validate, validation_pairs
    from .training.loop import load_stage_config
    from .weights import resolve_weights

    given = load_stage_config(FinetuneConfig, "finetune", args.config) if args.config else None
    jobs = []  # every name and config checked before the work
    for weights in args.weights:
        path = resolve_weights(weights)
        config = given or stored_finetune_config(path)
        if config is None:
            raise ValueError(f"{weights} records no finetuning config: pass --config (e.g. cpu-small)")
        jobs.append((weights, path, _with_image_size(config, args.image_size)))
    device = resolve_device(args.device)
    pairs: dict[FinetuneConfig, list] = {}
    for weights, path, config in jobs:
        if config not in pairs:
            pairs[config] = validation_pairs(config)
        metrics = validate(load_matcher(path).to(device), pairs[config])
        print(json_text({"weights": weights, "config": args.config or "stored",
                         "image_size": list(config.homography.image_size),
                         **{k: round(v, 2) for k, v in metrics.items()}}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The ``pmatch-sfm`` argument parser with every subcommand."""
    parser = argparse.ArgumentParser(prog="pmatch-sfm", description="PMatch dense matching for COLMAP SfM")
    parser.add_argument("--version", action="version", version=f"pmatch-sfm {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help=VERBOSE_HELP)
    subparsers = parser.add_subparsers(dest="command", required=True)
    _add_reconstruct(subparsers)
    _add_localize(subparsers)
    _add_export(subparsers)
    _add_match(subparsers)
    _add_train(subparsers)
    _add_verbose_everywhere(subparsers)
    return parser


VERBOSE_HELP = "debug logging and COLMAP's own log lines (by default only its warnings show)"


def _add_verbose_everywhere(subparsers: argparse._SubParsersAction) -> None:
    """Accepts ``-v`` after any subcommand too (``pmatch-sfm reconstruct ... -v``)."""
    for sub in subparsers.choices.values():
        # SUPPRESS: a subcommand without -v leaves the top-level value alone.
        sub.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help=VERBOSE_HELP)
        for action in sub._actions:
            if isinstance(action, argparse._SubParsersAction):
                _add_verbose_everywhere(action)


USAGE_ERRORS = (FileNotFoundError, ValueError, KeyError, CheckpointMismatchError)
"""Errors in what the user passed: exit code 2. Other failures exit with 1."""


def describe_error(error: Exception) -> tuple[int, str]:
    """The exit code and the one-line message of an error that ends a command.

    Args:
        error: what stopped the command.

    Returns:
        ``(code, message)``: 2 for usage errors (:data:`USAGE_ERRORS`), 1 for other failures.
    """
    detail = (error.strerror if isinstance(error, DiskFullError) else str(error)).strip()
    detail = " ".join(detail.split("\n")[0].split()) or type(error).__name__
    if is_disk_full(error):
        if not isinstance(error, DiskFullError):
            detail = f"the disk is full ({detail})"
        return 1, f"{detail}; free some space, then rerun the same command to resume"
    if isinstance(error, USAGE_ERRORS):
        return 2, detail
    if isinstance(error, (OSError, CommandFailure)):
        return 1, detail
    return 1, f"{type(error).__name__}: {detail} (rerun with -v for the traceback)"


@contextlib.contextmanager
def _termination_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into ``KeyboardInterrupt`` while a command runs, so its clean-up still happens."""
    def interrupt(signum: int, frame: object) -> None:
        raise KeyboardInterrupt
    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except ValueError:  # not the main thread: leave the signal alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv: list[str] | None = None) -> int:
    """Run the ``pmatch-sfm`` command line.

    Args:
        argv: the arguments (``None``: ``sys.argv[1:]``).

    Returns:
        The exit code: 0 on success, 1 for a failure, 2 for a usage error, 130 when interrupted.
        Errors are one line on standard error; ``-v`` shows the traceback of unexpected ones.
    """
    args = build_parser().parse_args(argv)
    configure_logging(args.verbose)
    try:
        with _termination_as_interrupt():
            return args.run(args)
    except KeyboardInterrupt:
        print(f"pmatch-sfm {args.command}: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    except Exception as error:
        code, message = describe_error(error)
        if args.verbose and code == 1:
            raise
        print(f"pmatch-sfm {args.command}: error: {message}", file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
