"""Training throughput on this machine: optimisation steps and data generation, measured apart.

For each stage (pMIM pretraining and finetuning, ``small`` preset at the shipped cpu-small
settings) one fixed batch is optimised ``--steps`` times after a warm-up step: pairs per second
of the model alone. Data generation (homography pairs, rendered scenes, and the ground truth of
depth pairs as the real-data readers make it) is timed in the same process, single-threaded, as
it runs in a data-loading worker. ``--bfloat16`` also times each stage under CPU bfloat16
autocast; the trainer autocasts on CUDA only, because on this project's 2-core AMX CPU it saved
just 4% of a finetuning step and 16% of a pMIM step
(``benchmark_results/training_throughput_fused_loss_2026-12-14.json``).

    python -m pipelines.benchmark_training --steps 5
    python -m pipelines.benchmark_training --steps 0 --data-pairs 40   # data generation only
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from pmatch_sfm.strict_json import json_text, write_json
from pmatch_sfm.synthetic.homography_pairs import sample_pair
from pmatch_sfm.synthetic.planar_scenes import sample_scene_pair
from pmatch_sfm.synthetic.rendering import render, sample_cameras, sample_scene
from pmatch_sfm.training.datasets import View, pair_sample
from pmatch_sfm.training.finetune import FinetuneConfig, FinetuneTask, SyntheticPairs
from pmatch_sfm.training.loop import load_stage_config
from pmatch_sfm.training.pmim import PretrainConfig, PretrainTask


def time_steps(task, config, steps: int, bfloat16: bool = False) -> float:
    """Seconds per optimisation step on one fixed batch (after one warm-up step), optionally
    with the forward pass under CPU bfloat16 autocast."""
    torch.manual_seed(0)
    model = task.build(None).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    batch = torch.utils.data.default_collate([task.dataset[i] for i in range(config.batch_size)])
    times = []
    for step in range(steps + 1):
        start = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bfloat16):
            loss, _ = task.loss(model, batch, step, torch.Generator().manual_seed(step))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        times.append(time.perf_counter() - start)
    return float(np.median(times[1:]))


def time_data(data: SyntheticPairs, count: int) -> dict[str, float]:
    """Seconds per pair of each generator, single-threaded."""
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    size = data.homography.image_size
    start = time.perf_counter()
    for _ in range(count):
        sample_pair(data.photos[int(rng.integers(len(data.photos)))], rng, data.homography, data.photometric)
    homography = (time.perf_counter() - start) / count
    start = time.perf_counter()
    for _ in range(count):
        sample_scene_pair(data.textures, rng, size)
    scene = (time.perf_counter() - start) / count
    return {"homography_pair_s": homography, "scene_pair_s": scene,
            "depth_pair_s": time_depth_pairs(data.textures, size, count, rng)}


def time_depth_pairs(photos: list[np.ndarray], size: tuple[int, int], count: int, rng: np.random.Generator) -> float:
    """Seconds per pair of :func:`datasets.pair_sample` (truth at 4 strides, plane segments) on
    rendered depth maps: what a MegaDepth / ScanNet / COLMAP item costs beyond reading its files."""
    total = 0.0
    for _ in range(count):
        scene = sample_scene(photos, rng)
        cameras = sample_cameras(rng, scene, size)
        views = []
        for camera in cameras:
            view = render(scene.surfaces, camera)
            depth = np.where(np.isfinite(view.depth), view.depth, 0.0).astype(np.float32)
            views.append(View(view.image, depth, camera.K, np.eye(3), size))
        pose0, pose1 = (np.vstack([np.hstack([c.R, c.t[:, None]]), [0, 0, 0, 1]]) for c in cameras)
        start = time.perf_counter()
        pair_sample(*views, pose1 @ np.linalg.inv(pose0))
        total += time.perf_counter() - start
    return total / count


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=5, help="optimisation steps timed per stage (0: data only)")
    parser.add_argument("--data-pairs", type=int, default=10)
    parser.add_argument("--bfloat16", action="store_true", help="also time CPU bfloat16 autocast")
    parser.add_argument("--output", type=Path)
    args = parser.parse_args(argv)
    threads = torch.get_num_threads()
    finetune = load_stage_config(FinetuneConfig, "finetune", "cpu-small")
    pretrain = load_stage_config(PretrainConfig, "pretrain", "cpu-small")
    results = {"threads": threads}
    for name, config, task in (("pretrain", pretrain, PretrainTask(pretrain)),
                               ("finetune", finetune, FinetuneTask(finetune))):
        if args.steps == 0:
            continue
        seconds = time_steps(task, config, args.steps)
        results[name] = {"image_size": list(config.homography.image_size), "batch_size": config.batch_size,
                         "seconds_per_step": seconds, "pairs_per_second": config.batch_size / seconds}
        if args.bfloat16:
            results[name]["bfloat16_seconds_per_step"] = time_steps(task, config, args.steps, bfloat16=True)
    results["data"] = time_data(SyntheticPairs.for_training(finetune), args.data_pairs)
    torch.set_num_threads(threads)
    print(json_text(results, indent=2))
    if args.output:
        write_json(args.output, results)
    return results


if __name__ == "__main__":
    main()
