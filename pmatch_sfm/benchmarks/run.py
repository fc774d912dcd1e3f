"""A whole benchmark run: every method of a :class:`~.config.BenchmarkConfig` through its suites."""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import torch

from .config import DEFAULT_OUTPUT, BenchmarkConfig
from .data import check_data
from .homography import suite_homography
from .methods import Method, build_methods
from .pose import dataset_pose_pairs, suite_dataset_pose, suite_pose
from .real import suite_real
from .report import Results, write_report
from .sfm_suite import suite_sfm
from .speed import suite_speed

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class BenchmarkRun:
    """What a run measured and where it wrote it.

    Attributes:
        results: suite -> its rows (the data sets' pose rows under ``megadepth``, ``scannet``).
        json: ``benchmark.json``: the environment, the config and the results.
        markdown: ``benchmark.md``: the environment and one table per suite.
    """

    results: Results
    json: Path
    markdown: Path


def suite_rows(suite: str, methods: dict[str, Method], config: BenchmarkConfig) -> list[dict]:
    """The rows of one of the standard suites, run as ``config`` says."""
    if suite == "real":
        return suite_real(methods)
    if suite == "homography":
        return suite_homography(methods, config.quick, Path(config.photos) if config.photos else None)
    if suite == "pose":
        return suite_pose(methods, config.quick, config.pose_pairs)
    if suite == "sfm":
        return suite_sfm(methods, config.quick, config.adjust_keypoints)
    return suite_speed(methods, config.quick)


def run_benchmark(config: BenchmarkConfig, output: Path | None = None,
                  on_suite: Callable[[str, list[dict]], None] | None = None) -> BenchmarkRun:
    """Run every method of ``config`` through its suites, then its data sets, and write the report.

    What the suites read is checked, and the methods are built, before any suite runs. Every
    method sees the same images at their native size (each resizes internally as it was designed
    to); every pose or homography comes from the same OpenCV RANSAC; a method that fails on a pair
    records the failure (an infinite error) and the suite goes on.

    Args:
        config: what to compare, on which suites.
        output: the folder for ``benchmark.json`` and ``benchmark.md`` (default:
            :data:`~.config.DEFAULT_OUTPUT`).
        on_suite: called with each suite's name and rows as soon as it finishes.

    The methods run on ``config.threads`` torch threads; the previous number is restored after.

    Returns:
        The results and the files written.

    Raises:
        MissingBenchmarkData: data or a package the suites or methods need is not installed.
        FileNotFoundError: a checkpoint or data set path of the config does not exist.
    """
    check_data(config)
    datasets = dataset_pose_pairs(config)
    threads = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        methods = build_methods(config.methods)
        results: Results = {}
        for suite in (*config.suites, *datasets):
            start = time.perf_counter()
            results[suite] = (suite_dataset_pose(methods, datasets[suite], config.quick) if suite in datasets
                              else suite_rows(suite, methods, config))
            logger.info("suite %s done in %.0f s", suite, time.perf_counter() - start)
            if on_suite is not None:
                on_suite(suite, results[suite])
    finally:
        torch.set_num_threads(threads)
    json_path, markdown_path = write_report(results, config, DEFAULT_OUTPUT if output is None else output)
    return BenchmarkRun(results, json_path, markdown_path)
