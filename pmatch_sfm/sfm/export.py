"""``pmatch-sfm export-mvs``: what downstream multi-view stereo needs from a reconstruction.

Writes into the output folder:

* an undistorted COLMAP dense workspace (``images/``, ``sparse/``, ``stereo/`` with patch-match
  configs) by pycolmap, ready for COLMAP's patch-match stereo or OpenMVS's ``InterfaceCOLMAP``;
* ``sparse_points.ply``: the model's points with their colours;
* ``dense_correspondences.h5``: for each image, its best partners (most shared 3-D points), the
  dense warp and certainty of the pair at full image resolution, computed on the UNDISTORTED
  images so they agree with the workspace's cameras. Layout, one group per pair
  (:func:`pmatch_sfm.matching.h5.pair_key`):

  - ``warp0to1`` ``(H0, W0, 2)`` float32: for the centre of every pixel of image 0, its match in
    image 1 in pixels, COLMAP convention (the centre of the top-left pixel is (0.5, 0.5));
  - ``certainty0to1`` ``(H0, W0)`` float16 in [0, 1] (0 where the match leaves image 1);
  - ``warp1to0``, ``certainty1to0``: the same from image 1;
  - attributes ``name0``, ``name1``, ``size0``, ``size1`` ((H, W)) and ``shared_points``.
"""

from __future__ import annotations

import itertools
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import h5py
import numpy as np
import pycolmap
import torch
from tqdm import tqdm

from ..errors import CommandFailure
from ..images import load_image
from ..matching.h5 import pair_key
from ..model.pmatch import PMatch
from ..model.spec import ModelSpec
from ..storage import WRITE_MARGIN, check_output_avoids_inputs, check_output_folder, require_free_space
from .image_set import file_digest, is_run_folder
from .mapping import read_model

logger = logging.getLogger(__name__)

DenseField = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(warp0to1 (H0, W0, 2), certainty0to1 (H0, W0), warp1to0 (H1, W1, 2), certainty1to0 (H1, W1))``."""
DenseMatcher = Callable[[Path, Path], DenseField]

PAIRS_PER_IMAGE = 2
"""Dense partners exported per image: those sharing the most 3-D points with it."""
MIN_SHARED_POINTS = 30
"""A pair sharing fewer 3-D points than this gets no dense correspondences."""


class PMatchDense:
    """PMatch as a :data:`DenseMatcher`: the symmetric dense result resized to full resolution."""

    def __init__(self, model: PMatch):
        self.model = model

    def __call__(self, path0: Path, path1: Path) -> DenseField:
        """The dense field of both directions of the pair, at the full resolution of each image."""
        # A model's images, undistorted: their size was checked when the model was made.
        image0, image1 = load_image(path0, max_pixels=None), load_image(path1, max_pixels=None)
        with torch.inference_mode():
            result = self.model.match(image0, image1, symmetric=True)
        out = []
        for direction, certainty, size in (("0to1", result.certainty0to1, image0.shape[:2]),
                                           ("1to0", result.certainty1to0, image1.shape[:2])):
            target = result.pixels(direction)[1][0].numpy()
            # Working-grid pixel centres map onto original pixel centres under cv2's resize.
            out.append(cv2.resize(target, (size[1], size[0]), interpolation=cv2.INTER_LINEAR))
            out.append(cv2.resize(certainty[0].numpy(), (size[1], size[0]), interpolation=cv2.INTER_LINEAR))
        return out[0], out[1], out[2], out[3]


def best_pairs(model: pycolmap.Reconstruction, per_image: int = PAIRS_PER_IMAGE,
               min_shared: int = MIN_SHARED_POINTS) -> list[tuple[str, str, int]]:
    """For each registered image, its ``per_image`` partners sharing the most 3-D points.

    Returns ``(name0, name1, shared)`` with each pair once, most shared first; pairs sharing
    fewer than ``min_shared`` points are left out.
    """
    shared: dict[tuple[int, int], int] = {}
    for point in model.points3D.values():
        images = sorted({element.image_id for element in point.track.elements})
        for pair in itertools.combinations(images, 2):
            shared[pair] = shared.get(pair, 0) + 1
    partners: dict[int, list[tuple[int, tuple[int, int]]]] = {}
    for pair, count in shared.items():
        if count >= min_shared:
            for image_id in pair:
                partners.setdefault(image_id, []).append((count, pair))
    chosen: dict[tuple[int, int], int] = {}
    for candidates in partners.values():
        chosen.update({pair: count for count, pair in sorted(candidates, reverse=True)[:per_image]})
    ordered = sorted(chosen.items(), key=lambda item: -item[1])
    return [(model.image(a).name, model.image(b).name, count) for (a, b), count in ordered]


WORKSPACE_ENTRIES = ("images", "sparse", "stereo", "run-colmap-*.sh", "sparse_points.ply", "dense_correspondences.h5")
"""What an export writes in its output folder (names or patterns)."""


def changed_images(image_root: Path, names: list[str], digests: dict[str, str]) -> list[str]:
    """The images among ``names`` whose content differs from the ``digests`` recorded by their run.

    Args:
        image_root: the image folder.
        names: image names relative to it.
        digests: name -> :func:`~pmatch_sfm.sfm.image_set.file_digest` at reconstruction time;
            images without one are not checked.

    Returns:
        The changed names, in the order of ``names``.
    """
    return [n for n in names if n in digests and file_digest((Path(image_root) / n).read_bytes()) != digests[n]]


def check_model_images(model: pycolmap.Reconstruction, image_root: Path, digests: dict[str, str] | None) -> list[str]:
    """The names of the model's registered images, once each is found unchanged under ``image_root``.

    Args:
        model: the model.
        image_root: its images.
        digests: image name -> content hash recorded when the model was made (``None``: unchecked).

    Returns:
        The registered images' names.

    Raises:
        FileNotFoundError: model images are missing.
        pmatch_sfm.errors.CommandFailure: model images changed since the model was made.
    """
    names = [model.image(i).name for i in model.reg_image_ids()]
    missing = [n for n in names if not (Path(image_root) / n).is_file()]
    if missing:
        raise FileNotFoundError(f"{len(missing)} model images are not under {image_root}, e.g. {missing[0]}")
    changed = changed_images(image_root, names, digests or {})
    if changed:
        shown = ", ".join(changed[:5]) + (f" and {len(changed) - 5} more" if len(changed) > 5 else "")
        raise CommandFailure(f"{len(changed)} model images under {image_root} changed since they were "
                             f"reconstructed: {shown}; restore them, or reconstruct again")
    return names


def model_and_images(source: Path, images: Path | None = None) -> tuple[Path, Path]:
    """The model folder and image folder to export from a run folder or a COLMAP model folder.

    Args:
        source: a ``pmatch-sfm reconstruct`` run folder (its ``sparse/0`` is used) or a COLMAP
            model folder.
        images: the model's image folder; ``None``: the run's, from its ``summary.json``.

    Returns:
        ``(model folder, image folder)``.

    Raises:
        FileNotFoundError: the run has no model or no summary yet, or ``source`` holds no model.
        ValueError: ``source`` is a model folder and ``images`` was not given.
    """
    is_run = is_run_folder(source)
    model_dir = source / "sparse" / "0" if is_run else source
    if is_run and not model_dir.is_dir():
        raise FileNotFoundError(f"the run folder {source} has no model yet ({model_dir} is missing): finish "
                                "`pmatch-sfm reconstruct` into it first, or pass a COLMAP model folder")
    read_model(model_dir)
    if images is not None:
        return model_dir, images
    summary = source / "summary.json"
    if not is_run:
        raise ValueError(f"{source} is a COLMAP model, not a reconstruct run folder: pass --images "
                         "(the folder of its images)")
    if not summary.is_file():
        raise FileNotFoundError(f"the run folder {source} has no summary.json, which names its image folder: "
                                "rerun the same `pmatch-sfm reconstruct` command to finish it, or pass --images")
    return model_dir, Path(json.loads(summary.read_text())["image_root"])


def export_mvs(model_dir: Path, image_root: Path, output: Path, dense: DenseMatcher | None, *,
               pairs_per_image: int = PAIRS_PER_IMAGE, min_shared: int = MIN_SHARED_POINTS,
               digests: dict[str, str] | None = None) -> dict[str, object]:
    """Write the workspace, the PLY and (with a ``dense`` matcher) the dense correspondences.

    Args:
        model_dir: the COLMAP model.
        image_root: its images.
        output: the workspace folder (see :data:`WORKSPACE_ENTRIES`).
        dense: the dense matcher (``None``: no dense correspondences).
        pairs_per_image: dense partners per image.
        min_shared: 3-D points a pair must share to get dense correspondences.
        digests: image name -> content hash recorded when the model was made (``None``: unchecked).

    Returns:
        A summary: image count, exported pairs and the written paths.

    Raises:
        FileNotFoundError: model images are missing.
        pmatch_sfm.errors.CommandFailure: model images changed since the model was made.
    """
    model = read_model(model_dir)
    names = check_model_images(model, image_root, digests)
    output.mkdir(parents=True, exist_ok=True)
    images_bytes = sum((Path(image_root) / n).stat().st_size for n in names)
    require_free_space(output, 2 * images_bytes + WRITE_MARGIN, "the undistorted images")
    pycolmap.undistort_images(str(output), str(model_dir), str(image_root), output_type="COLMAP")
    ply = output / "sparse_points.ply"
    model.export_PLY(str(ply))
    summary: dict[str, object] = {"images": len(names), "workspace": str(output), "ply": str(ply)}
    if dense is None:
        return summary
    undistorted = pycolmap.Reconstruction(str(output / "sparse"))
    pairs = best_pairs(undistorted, pairs_per_image, min_shared)
    path = output / "dense_correspondences.h5"
    with h5py.File(path, "w") as f:
        for name0, name1, count in tqdm(pairs, desc="dense correspondences", unit="pair"):
            warp01, cert01, warp10, cert10 = dense(output / "images" / name0, output / "images" / name1)
            # HDF5 cannot recover from a disk that fills up while it writes: check first.
            require_free_space(output, warp01.nbytes + warp10.nbytes + WRITE_MARGIN, f"the dense field of {name0}")
            group = f.create_group(pair_key(name0, name1))
            group.create_dataset("warp0to1", data=warp01.astype(np.float32), compression="gzip")
            group.create_dataset("certainty0to1", data=cert01.astype(np.float16), compression="gzip")
            group.create_dataset("warp1to0", data=warp10.astype(np.float32), compression="gzip")
            group.create_dataset("certainty1to0", data=cert10.astype(np.float16), compression="gzip")
            group.attrs.update({"name0": name0, "name1": name1, "size0": cert01.shape, "size1": cert10.shape,
                                "shared_points": count})
    summary |= {"dense_pairs": len(pairs), "dense_correspondences": str(path)}
    return summary


@dataclass(frozen=True)
class ExportConfig:
    """What :func:`export_workspace` exports besides the undistorted workspace.

    Attributes:
        pairs_per_image: dense partners per image, those that share the most points with it;
            0: no dense correspondences (and no weights loaded).
        model: the PMatch weights and device of the dense correspondences.
    """

    pairs_per_image: int = PAIRS_PER_IMAGE
    model: ModelSpec = field(default_factory=ModelSpec)

    def __post_init__(self) -> None:
        if self.pairs_per_image < 0:
            raise ValueError(f"pairs_per_image must be 0 (none) or more, got {self.pairs_per_image}")


def export_workspace(source: Path, output: Path, images: Path | None = None,
                     config: ExportConfig | None = None) -> dict[str, object]:
    """``pmatch-sfm export-mvs``: :func:`export_mvs` of a run folder or a COLMAP model, with PMatch.

    The source is checked before the output folder is created, and both before the weights load.

    Args:
        source: a ``pmatch-sfm reconstruct`` run folder (its ``sparse/0`` is used) or a COLMAP
            model folder (see :func:`model_and_images`).
        output: the workspace folder, created if needed.
        images: the model's image folder; ``None``: the run's, from its ``summary.json``.
        config: the dense partners and the model (``None``: the defaults).

    Returns:
        The summary of :func:`export_mvs`; ``dense_pairs`` and ``dense_correspondences`` only
        when dense correspondences were exported.

    Raises:
        FileNotFoundError: ``source`` holds no model, or the run no summary (see
            :func:`model_and_images`), or model images are missing.
        ValueError: ``source`` is a model folder and ``images`` was not given, or ``output``
            cannot be a folder, or it would write into the model's folder or image folder (see
            :data:`WORKSPACE_ENTRIES`).
        pmatch_sfm.errors.CommandFailure: model images changed since the run reconstructed them.
    """
    config = ExportConfig() if config is None else config
    model_dir, image_root = model_and_images(source, images)
    check_output_avoids_inputs(output, WORKSPACE_ENTRIES, {"the model's image folder": image_root,
                                                           "the model folder": model_dir})
    check_model_images(read_model(model_dir), image_root, recorded_digests(source))
    check_output_folder(output)
    dense = PMatchDense(config.model.load()) if config.pairs_per_image > 0 else None
    return export_mvs(model_dir, image_root, output, dense, pairs_per_image=max(config.pairs_per_image, 1))


def recorded_digests(source: Path) -> dict[str, str] | None:
    """The image content hashes a run recorded in its ``summary.json`` (``None``: not a run, or none recorded)."""
    summary = Path(source) / "summary.json"
    if not is_run_folder(source) or not summary.is_file():
        return None
    return json.loads(summary.read_text()).get("image_digests")
