"""Does certainty rank correct dense matches above wrong ones, near depth edges and away from them?

    python -m scripts.experiments.certainty_ranking -o benchmark_results/certainty_small-v0.10 \\
        --weights small-v0.10 runs/occlusion/best.pth

For every weights file, on the Middlebury motorcycle (disparity ground truth; occluded pixels
have none and are left out) and on rendered ``clutter`` scene pairs textured with the benchmark
photos (exact ground truth; pixels the other view does not see count as wrong matches), every
pixel of the dense warp is a match. A match is correct within 3 px. Pixels are split by their
distance to the nearest depth edge (``DEPTH_EDGE_BAND_PX`` of the benchmark). For each split:

* ``precision``: share correct; ``top10/25/50``: share correct among the 10/25/50% most certain;
* ``auroc``: the chance that a random correct match is more certain than a random wrong one;
* a calibration table: share correct per certainty bin.

The same metrics rank the candidates of the selection (:mod:`pmatch_sfm.matching.selection`):
the matches the pipeline samples, propagates and refines with the defaults of
``pmatch-sfm reconstruct``, twice as many as it keeps. They are ranked twice: by their
certainty, and by the normalised correlation of their two patches (11x11, the image-1 patch
through the match's affine map), the score that the selection ranks by and that photometric
verification (``--subpixel 5:0.7:DISCARD``) thresholds. The correlation is mapped from
``[-1, 1]`` to ``[0, 1]`` for the calibration table.

Writes ``results.json``, ``README.md``, ``ranking.png`` (dense pixels: calibration and precision
against the share kept, near edges and away from them) and ``candidates_ranking.png`` (the
selection's candidates).
"""

from __future__ import annotations

import argparse
import platform
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from pipelines.figures import offscreen_pyplot, save_figure
from pmatch_sfm.benchmarks.data import benchmark_photos, motorcycle
from pmatch_sfm.benchmarks.real import DEPTH_EDGE_BAND_PX
from pmatch_sfm.matching.dense import DenseMatchingConfig, sample_pair_matches
from pmatch_sfm.matching.patches import match_correlation
from pmatch_sfm.matching.subpixel import matches_affine
from pmatch_sfm.metrics import disparity_errors, distance_to_depth_edges, distance_to_edges, values_at_pixels
from pmatch_sfm.model.pmatch import PMatch
from pmatch_sfm.strict_json import write_json
from pmatch_sfm.synthetic.rendering import correspondence, render, sample_cameras, sample_scene

CORRECT_PX = 3.0
TOP_SHARES = (0.10, 0.25, 0.50)
BINS = np.array([0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 1.0])
RENDERED_SEEDS = range(7000, 7008)
"""Seeds of the rendered pairs: none of them is a training seed (training draws ``[seed, index]``)."""


def auroc(correct: np.ndarray, certainty: np.ndarray) -> float:
    """Probability that a random correct match is more certain than a random wrong one (ties: half)."""
    positives, negatives = int(correct.sum()), int((~correct).sum())
    if positives == 0 or negatives == 0:
        return float("nan")
    order = np.argsort(certainty, kind="stable")
    ranks = np.empty(len(certainty))
    sorted_values = certainty[order]
    # Average ranks over ties.
    _, first, counts = np.unique(sorted_values, return_index=True, return_counts=True)
    ranks[order] = np.repeat(first + (counts - 1) / 2.0, counts) + 1
    return float((ranks[correct].sum() - positives * (positives + 1) / 2) / (positives * negatives))


def ranking(correct: np.ndarray, certainty: np.ndarray) -> dict:
    """The metrics of the module docstring for ``(N,)`` bool ``correct`` and float ``certainty``."""
    if len(correct) == 0:
        return {"pixels": 0}
    order = np.argsort(-certainty, kind="stable")
    row = {"pixels": len(correct), "precision": float(100 * correct.mean()), "auroc": auroc(correct, certainty)}
    for share in TOP_SHARES:
        top = order[:max(1, int(round(share * len(order))))]
        row[f"top{int(share * 100)}"] = float(100 * correct[top].mean())
    which = np.clip(np.digitize(certainty, BINS[1:-1]), 0, len(BINS) - 2)
    row["calibration"] = [{"low": float(BINS[b]), "high": float(BINS[b + 1]), "pixels": int((which == b).sum()),
                           "correct": float(100 * correct[which == b].mean()) if (which == b).any() else None}
                          for b in range(len(BINS) - 1)]
    correct_so_far = np.cumsum(correct[order])
    curve_at = np.unique(np.geomspace(1, len(order), 60).astype(int)) - 1
    row["precision_by_share_kept"] = [[float((i + 1) / len(order)), float(100 * correct_so_far[i] / (i + 1))]
                                      for i in curve_at]
    return row


def motorcycle_pixels(model: PMatch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Correct, certainty and distance to depth edges ``(N,)`` of the motorcycle's dense warp."""
    left, right, disparity = motorcycle()
    with torch.inference_mode():
        result = model.match(left, right)
    source, target = result.pixels("0to1")
    source, target = source.reshape(-1, 2).numpy(), target[0].reshape(-1, 2).numpy()
    errors, valid = disparity_errors(disparity, source, target)
    edges = values_at_pixels(distance_to_depth_edges(disparity), source)
    certainty = result.certainty0to1[0].reshape(-1).numpy()
    return errors[valid] <= CORRECT_PX, certainty[valid], edges[valid]


def depth_edge_distance(depth: np.ndarray, surface: np.ndarray, jump: float = 0.03) -> np.ndarray:
    """``(H, W)`` distance in pixels to the nearest occlusion edge of a rendered view.

    An edge separates 4-neighbours on different surfaces whose depths differ by more than
    ``jump`` (relative), or a surface from empty space.
    """
    def differs(a: tuple, b: tuple) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return (surface[a] != surface[b]) & ~(np.abs(depth[a] - depth[b]) <= jump * np.minimum(depth[a], depth[b]))
    return distance_to_edges(surface < 0, differs)


def rendered_pairs(size: tuple[int, int] = (480, 640)) -> list[tuple]:
    """The rendered ``clutter`` pairs: image0, image1, view 0's warp to view 1 and co-visibility, its
    distance to depth edges and its pixels with a surface (``(H, W)`` maps, view 0's pixels)."""
    photos, pairs = benchmark_photos(), []
    for seed in RENDERED_SEEDS:
        rng = np.random.default_rng(seed)
        scene = sample_scene(photos, rng, "clutter")
        cam0, cam1 = sample_cameras(rng, scene, size, max_angle_deg=40)
        view0, view1 = render(scene.surfaces, cam0), render(scene.surfaces, cam1)
        warp, covisible = correspondence(view0, view1)
        pairs.append((view0.image, view1.image, warp, covisible & (view0.surface >= 0),
                      depth_edge_distance(view0.depth, view0.surface), view0.surface >= 0))
    return pairs


def rendered_pixels(model: PMatch, pairs: list[tuple]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Correct, certainty and distance to depth edges ``(N,)`` over the rendered pairs' dense warps."""
    correct, certainty, edges = [], [], []
    for image0, image1, warp, covisible, edge_distance, known in pairs:
        with torch.inference_mode():
            result = model.match(image0, image1)
        source, target = result.pixels("0to1")
        source, target = source.reshape(-1, 2).numpy(), target[0].reshape(-1, 2).numpy()
        rows = np.clip(np.floor(source[:, 1]).astype(int), 0, warp.shape[0] - 1)
        cols = np.clip(np.floor(source[:, 0]).astype(int), 0, warp.shape[1] - 1)
        inside = known[rows, cols]
        error = np.linalg.norm(warp[rows, cols] - target, axis=1)
        correct.append((covisible[rows, cols] & (error <= CORRECT_PX))[inside])
        certainty.append(result.certainty0to1[0].reshape(-1).numpy()[inside])
        edges.append(edge_distance[rows, cols][inside])
    return np.concatenate(correct), np.concatenate(certainty), np.concatenate(edges)


def selection_candidates(model: PMatch, image0: np.ndarray, image1: np.ndarray) -> tuple[np.ndarray, ...]:
    """``keypoints0 (N, 2)``, ``keypoints1 (N, 2)``, ``certainty (N,)`` and ``correlation (N,)`` in
    ``[0, 1]`` of the candidates the default selection ranks: the matches ``pmatch-sfm
    reconstruct`` samples, propagates and refines, before the selection keeps half of them."""
    defaults = DenseMatchingConfig()
    config = replace(defaults, selection=None, num_matches=defaults.selection.candidates(defaults.num_matches))
    with torch.inference_mode():
        result = model.match(image0, image1, symmetric=True)
        matches = sample_pair_matches(result, image0, image1, config, seed=0)
        correlation = match_correlation(image0, image1, matches.keypoints0, matches.keypoints1,
                                        matches_affine(result, matches))
    return (matches.keypoints0.numpy().astype(np.float64), matches.keypoints1.numpy().astype(np.float64),
            matches.scores.numpy(), ((correlation.numpy() + 1) / 2).clip(0, 1))


def motorcycle_candidates(model: PMatch) -> tuple[np.ndarray, ...]:
    """Correct, certainty, correlation and distance to depth edges ``(N,)`` of the motorcycle's
    selection candidates."""
    left, right, disparity = motorcycle()
    keypoints0, keypoints1, certainty, correlation = selection_candidates(model, left, right)
    errors, valid = disparity_errors(disparity, keypoints0, keypoints1)
    edges = values_at_pixels(distance_to_depth_edges(disparity), keypoints0)
    return errors[valid] <= CORRECT_PX, certainty[valid], correlation[valid], edges[valid]


def rendered_candidates(model: PMatch, pairs: list[tuple]) -> tuple[np.ndarray, ...]:
    """Correct, certainty, correlation and distance to depth edges ``(N,)`` of the rendered pairs'
    selection candidates."""
    out = []
    for image0, image1, warp, covisible, edge_distance, known in pairs:
        keypoints0, keypoints1, certainty, correlation = selection_candidates(model, image0, image1)
        rows = np.clip(np.floor(keypoints0[:, 1]).astype(int), 0, warp.shape[0] - 1)
        cols = np.clip(np.floor(keypoints0[:, 0]).astype(int), 0, warp.shape[1] - 1)
        inside = known[rows, cols]
        correct = covisible[rows, cols] & (np.linalg.norm(warp[rows, cols] - keypoints1, axis=1) <= CORRECT_PX)
        out.append([a[inside] for a in (correct, certainty, correlation, edge_distance[rows, cols])])
    return tuple(np.concatenate(parts) for parts in zip(*out, strict=True))


def by_region(correct: np.ndarray, score: np.ndarray, edges: np.ndarray) -> dict:
    """:func:`ranking` near depth edges, away from them, and over all."""
    near = edges < DEPTH_EDGE_BAND_PX
    return {"near edges": ranking(correct[near], score[near]), "off edges": ranking(correct[~near], score[~near]),
            "all": ranking(correct, score)}


def evaluate(weights: str, pairs: list[tuple]) -> tuple[dict, dict]:
    """The rows of one weights file, per data set and region: of the dense pixels by certainty, and
    of the selection's candidates by each score (``{label: {data set: {region: ranking}}}``)."""
    model = PMatch.from_pretrained(weights).eval()
    dense = {"motorcycle": by_region(*motorcycle_pixels(model)),
             "rendered clutter": by_region(*rendered_pixels(model, pairs))}
    candidates: dict[str, dict] = {f"{weights}, by certainty": {}, f"{weights}, by patch correlation": {}}
    data_sets = {"motorcycle": motorcycle_candidates(model), "rendered clutter": rendered_candidates(model, pairs)}
    for data, (correct, certainty, correlation, edges) in data_sets.items():
        candidates[f"{weights}, by certainty"][data] = by_region(correct, certainty, edges)
        candidates[f"{weights}, by patch correlation"][data] = by_region(correct, correlation, edges)
    return {weights: dense}, candidates


def table(results: dict) -> list[str]:
    """Markdown rows of ``{label: {data set: {region: ranking}}}``."""
    lines = ["| weights | data | region | matches | precision | top 10% | top 25% | top 50% | AUROC |",
             "|---|---|---|---|---|---|---|---|---|"]
    for label, sets in results.items():
        for data, regions in sets.items():
            for region, r in regions.items():
                if r["pixels"]:
                    lines.append(f"| {label} | {data} | {region} | {r['pixels']} | {r['precision']:.1f} | "
                                 f"{r['top10']:.1f} | {r['top25']:.1f} | {r['top50']:.1f} | {100 * r['auroc']:.1f} |")
    return lines


def markdown(dense: dict, candidates: dict, command: str) -> str:
    """The summary tables of the README."""
    lines = ["# Certainty ranking of dense matches", "", f"Command: `{command}`", "",
             f"A match is correct within {CORRECT_PX:g} px; near edges: within {DEPTH_EDGE_BAND_PX:g} px of a "
             "depth edge. Precision of all matches, of the 10/25/50% ranked first, and AUROC (x100).", "",
             "## Every pixel of the dense warp, by certainty", "", *table(dense), "",
             "![calibration and ranking](ranking.png)", "",
             "## The selection's candidates (sampled, propagated, refined), by certainty and by patch correlation",
             "", *table(candidates), "", "![selection candidates](candidates_ranking.png)"]
    return "\n".join(lines) + "\n"


def plot(results: dict, output: Path) -> None:
    """Calibration (share correct per score bin) and precision against share kept, per data set and
    region, of ``{label: {data set: {region: ranking}}}``."""
    plt = offscreen_pyplot()
    data_sets = list(next(iter(results.values())))
    fig, axes = plt.subplots(2, 2 * len(data_sets), figsize=(5 * len(data_sets) * 2, 8))
    for column, (data, region) in enumerate((d, r) for d in data_sets for r in ("near edges", "off edges")):
        for weights, sets in results.items():
            r = sets[data][region]
            if not r["pixels"]:
                continue
            bins = [b for b in r["calibration"] if b["correct"] is not None and b["pixels"] >= 50]
            axes[0, column].plot([(b["low"] + b["high"]) / 2 for b in bins], [b["correct"] for b in bins], "o-",
                                 label=weights)
            curve = np.array(r["precision_by_share_kept"])
            axes[1, column].plot(100 * curve[:, 0], curve[:, 1], label=weights)
        axes[0, column].plot([0, 1], [0, 100], "k:", lw=0.8)
        axes[0, column].set(title=f"{data}, {region}", xlabel="score", ylabel=f"% correct (<= {CORRECT_PX:g} px)",
                            ylim=(0, 100))
        axes[1, column].set(xscale="log", xlabel="% kept, highest score first", ylabel="% correct", ylim=(0, 100))
        axes[0, column].legend(fontsize=8)
    save_figure(fig, output)


def main() -> None:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--weights", nargs="+", default=["small-v0.10"],
                        help="shipped weights by name or checkpoint paths")
    args = parser.parse_args()
    pairs = rendered_pairs()
    dense, candidates = {}, {}
    for weights in args.weights:
        dense_rows, candidate_rows = evaluate(weights, pairs)
        dense |= dense_rows
        candidates |= candidate_rows
    args.output.mkdir(parents=True, exist_ok=True)
    write_json(args.output / "results.json", {"machine": platform.machine(), "results": dense,
                                               "candidates": candidates}, indent=1)
    command = "python -m scripts.experiments.certainty_ranking " + " ".join(sys.argv[1:])
    (args.output / "README.md").write_text(markdown(dense, candidates, command))
    plot(dense, args.output / "ranking.png")
    plot(candidates, args.output / "candidates_ranking.png")
    print(markdown(dense, candidates, command))


if __name__ == "__main__":
    main()
