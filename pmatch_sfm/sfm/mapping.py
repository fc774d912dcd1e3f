"""Sparse mapping with pycolmap: incremental (default), global (GLOMAP) or hierarchical.

Every sub-model is kept and written to ``sparse/<i>`` in order of decreasing number of
registered images, so ``sparse/0`` is always the largest.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2  # noqa: F401  (before pycolmap: the other order makes cv2's PNG writes abort)
import pycolmap
from tqdm import tqdm

logger = logging.getLogger(__name__)

MAPPERS = ("incremental", "global", "hierarchical")


@dataclass(frozen=True)
class MappingConfig:
    """Mapping options.

    Attributes:
        mapper: ``incremental``, ``global`` or ``hierarchical``.
        min_num_matches: verified inliers a pair needs to be used.
        num_threads: ``-1`` for all cores.
        seed: random seed of the mapper (results are repeatable for a given seed).
    """

    mapper: str = "incremental"
    min_num_matches: int = 15
    num_threads: int = -1
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mapper not in MAPPERS:
            raise ValueError(f"mapper {self.mapper!r} is not one of {', '.join(MAPPERS)}")


def read_model(path: Path) -> pycolmap.Reconstruction:
    """A COLMAP model folder (binary or text); ``FileNotFoundError`` saying what is missing."""
    if not (Path(path) / "images.bin").exists() and not (Path(path) / "images.txt").exists():
        raise FileNotFoundError(f"{path} is not a COLMAP model (no images.bin / images.txt); "
                                "pass a model folder such as a reconstruction's sparse/0")
    return pycolmap.Reconstruction(str(path))


def _incremental_options(config: MappingConfig) -> pycolmap.IncrementalPipelineOptions:
    options = pycolmap.IncrementalPipelineOptions()
    options.min_num_matches = config.min_num_matches
    options.num_threads = config.num_threads
    options.random_seed = config.seed
    return options


SCRATCH_PREFIX = ".mapping-"
"""Name prefix of the temporary folder a mapping writes into, next to its output folder."""


def remove_scratch_folders(folder: Path) -> None:
    """Delete the temporary mapping folders in ``folder``, left there by a mapping that was killed.

    Args:
        folder: the folder holding the mapping's output folder.
    """
    for scratch in Path(folder).glob(f"{SCRATCH_PREFIX}*"):
        if scratch.is_dir():
            shutil.rmtree(scratch, ignore_errors=True)


def run_mapping(database: Path, image_root: Path, output: Path,
                config: MappingConfig = MappingConfig()) -> list[pycolmap.Reconstruction]:
    """Map ``database`` into ``output/<i>`` (largest first); returns the models in that order.

    An empty list means no model could be initialised.
    """
    if output.exists():
        shutil.rmtree(output)
    output.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=output.parent, prefix=SCRATCH_PREFIX) as scratch:
        if config.mapper == "incremental":
            # pycolmap calls back once per attempt to register a next image (retries included).
            with tqdm(desc="mapping: image registrations", unit="attempt") as bar:
                models = pycolmap.incremental_mapping(str(database), str(image_root), scratch,
                                                      options=_incremental_options(config),
                                                      next_image_callback=lambda: bar.update(1))
        elif config.mapper == "global":
            options = pycolmap.GlobalPipelineOptions()
            options.min_num_matches = config.min_num_matches
            options.num_threads = config.num_threads
            options.random_seed = config.seed
            models = pycolmap.global_mapping(str(database), str(image_root), scratch, options=options)
        else:
            options = pycolmap.HierarchicalPipelineOptions()
            options.num_threads = config.num_threads
            options.incremental_options = _incremental_options(config)
            models = pycolmap.hierarchical_mapping(str(database), str(image_root), scratch, options=options)
        ordered = sorted(models.values(), key=lambda m: (-m.num_reg_images(), -m.num_points3D()))
        output.mkdir(parents=True)
        for index, model in enumerate(ordered):
            (output / str(index)).mkdir()
            model.write(str(output / str(index)))
    return ordered
