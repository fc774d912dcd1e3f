"""How reconstruction cost grows with the scene: 8, 20 and 40 views, PMatch against COLMAP SIFT.

The scene is a rendered courtyard (boxes inside four walls, textured only with scikit-image's
photos of the benchmark split, which no training set uses) seen by 40 cameras on a full circle, 9 degrees apart,
480x640, with ground truth. The 8- and 20-view scenes are the first 8 and 20 cameras (a growing
walk around the same scene). Every run is ``pmatch-sfm reconstruct`` in its own process, with
the true intrinsics given (``--camera-mode single --camera-model PINHOLE --camera-params``):

* ``sift``: COLMAP SIFT through the same stages, exhaustive and retrieval pairs, mapped by
  COLMAP's incremental mapper as it is (``--mapping-budget off --max-reprojection-error 4``);
* ``pmatch``: the shipped weights, exhaustive pairs, exhaustive with ``--screen-pairs``, and
  retrieval pairs; with the default mapping budget;
* ``pmatch, no budget``: the exhaustive run's database mapped again with ``--mapping-budget off``
  (the mapper sees every track), under ``--full-mapping-timeout``.

PMatch's dense matching dominates the cost and its result per pair does not depend on which run
asks for it, so every pair is matched once, in the first run that needs it, and later runs of
other view counts and pairings start from a copy of that match file (the cache reuses a pair
whose images have the same content). Each pair records the seconds it took when it was matched;
the reported ``matching`` time of every run is the sum of those seconds over the pairs the run
used, the other stages are timed in the run itself. Peak memory is the run's process peak (its
own high-water mark, :data:`PEAK_WRAPPER`): runs that found every pair in the cache did not run
the network. The host's speed can change during a benchmark (a shared CPU), so each row also
records the rate of a large matrix product just before its run (``host_gflops``): rows whose rates
differ much do not compare in seconds.

    python -m pipelines.benchmark_scale -o benchmark_results/scale_2026-12-17
    python -m pipelines.benchmark_scale -o OUT --views 8 20 --runs sift-exhaustive pmatch-exhaustive

Writes ``OUT/results.json`` (appended run by run, so a rerun skips finished runs), ``OUT/README.md``
(tables) and ``OUT/seconds_per_stage.png``. Needs scikit-image and matplotlib (``.[dev]``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np

from pipelines.figures import offscreen_pyplot, save_figure
from pipelines.profile_pair import matmul_gflops
from pmatch_sfm.strict_json import json_text, write_json

VIEWS = (8, 20, 40)
SCENE_SEED = 400
SCENE_PHOTOS = ("chelsea.png", "rocket.jpg", "coffee.png")
"""The scene's textures: scikit-image's benchmark-split photos only, so the scene is the same with or
without the optional Debian photo packages."""
SIZE = (480, 640)
RUNS = ("sift-exhaustive", "sift-retrieval", "pmatch-screened", "pmatch-exhaustive", "pmatch-retrieval",
        "pmatch-exhaustive-no-budget")
STAGES = ("images", "pairs", "screening", "matching", "merging", "database", "mapping")


def write_scenes(folder: Path, views: list[int]) -> dict[int, tuple[Path, Path]]:
    """Render the courtyard once and write the first ``n`` views for each ``n`` in ``views``."""
    from pmatch_sfm.synthetic.colmap_scenes import orbit_cameras, render_views, write_scene
    from pmatch_sfm.synthetic.rendering import sample_scene
    from pmatch_sfm.training.photos import load_photos, photo_files

    scenes = {n: (folder / f"views{n}" / "images", folder / f"views{n}" / "ground_truth") for n in views}
    if all(images.exists() and truth.exists() for images, truth in scenes.values()):
        return scenes
    photos = load_photos([p for p in photo_files("benchmark") if p.name in SCENE_PHOTOS])
    scene = sample_scene(photos, np.random.default_rng(SCENE_SEED), "courtyard")
    cameras = orbit_cameras(max(VIEWS), SIZE, target=(0.0, -0.6, 0.0), distance=4.5, arc_deg=351,
                            elevation_deg=15, elevation_wobble_deg=5)
    rendered = render_views(scene, cameras)
    for n, (images, _) in scenes.items():
        write_scene(rendered[:n], images.parent)
    return scenes


def intrinsics(truth: Path) -> str:
    """``fx,fy,cx,cy`` of the ground truth's single camera."""
    import pycolmap

    camera = next(iter(pycolmap.Reconstruction(str(truth)).cameras.values()))
    return ",".join(f"{v:.6g}" for v in camera.params)


PEAK_WRAPPER = """
import runpy, sys
report, module = sys.argv[1], sys.argv[2]
sys.argv = [module, *sys.argv[3:]]
try:
    runpy.run_module(module, run_name="__main__", alter_sys=True)
finally:
    with open("/proc/self/status") as status:
        peak = next(line.split()[1] for line in status if line.startswith("VmHWM:"))
    with open(report, "w") as out:
        out.write(peak)
"""
"""Runs ``python -m MODULE ARGS`` and writes the process's peak resident memory (KiB) to a file when
it ends: the kernel's high-water mark of the process's own memory since it started (``VmHWM``).
``os.wait4``'s ``ru_maxrss`` cannot serve: Linux counts a parent's resident memory into every child
it starts, so any run started by a large harness reads at least the harness's size."""


def run_command(command: list[str], log: Path, timeout: float | None) -> tuple[int | None, float, float | None]:
    """Run ``command`` (``python -m MODULE ARGS``) with its output in ``log``.

    Returns:
        The exit status (``None`` if it was stopped at ``timeout`` seconds), the wall seconds and
        the process's peak resident memory in MiB (:data:`PEAK_WRAPPER`; ``None`` for a run
        stopped at the timeout).
    """
    if command[1:2] != ["-m"]:
        raise ValueError(f"expected a python -m MODULE command line, got {command[:3]}")
    start = time.perf_counter()
    log.parent.mkdir(parents=True, exist_ok=True)
    report = log.with_suffix(".peak_kib")
    report.unlink(missing_ok=True)
    with open(log, "w") as output:
        process = subprocess.Popen([command[0], "-c", PEAK_WRAPPER, str(report), *command[2:]],
                                   stdout=output, stderr=subprocess.STDOUT)
        try:
            status = process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
            status = None
    if status not in (0, None):
        sys.stderr.write(log.read_text()[-3000:])
    peak = int(report.read_text()) / 1024 if report.exists() else None
    return status, time.perf_counter() - start, peak


def pair_seconds(matches: Path, pairs: list[tuple[str, str]]) -> float:
    """Sum of the recorded matching seconds of ``pairs`` (stored either way round) in a match file."""
    from pmatch_sfm.matching.h5 import find_pair

    with h5py.File(matches, "r") as f:
        found = [find_pair(a, b, f) for a, b in pairs]
        missing = [pair for pair, where in zip(pairs, found, strict=True) if where is None]
        if missing:
            raise KeyError(f"{matches} holds no matches for {len(missing)} pairs, e.g. {missing[0]}")
        return float(sum(f[key].attrs["seconds"] for key, _ in found))


def run_pairs(run: Path) -> list[tuple[str, str]]:
    """The pairs a finished run matched (after screening)."""
    from pmatch_sfm.sfm.pairs import read_pairs

    screened = run / "screened_pairs.txt"
    return read_pairs(screened if screened.exists() else run / "pairs.txt")


def seed_matches(run: Path, sources: list[Path]) -> None:
    """Start ``run`` from the largest match file of ``sources`` (the cache reuses what applies)."""
    files = [s / "matches.h5" for s in sources if (s / "matches.h5").exists()]
    if files and not (run / "matches.h5").exists():
        run.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(max(files, key=lambda p: p.stat().st_size), run / "matches.h5")


def row_of(run: Path, name: str, views: int, status: int | None, wall: float, peak: float | None,
           host_gflops: float) -> dict:
    """One result row from a run folder's ``summary.json`` (``host_gflops``: the host's matrix-product rate)."""
    row = {"run": name, "views": views, "wall_seconds": round(wall, 1),
           "peak_memory_mib": None if peak is None else round(peak), "host_gflops": round(host_gflops)}
    if status is None:
        return row | {"error": f"stopped at the timeout after {wall:.0f} s"}
    summary_path = run / "summary.json"
    if status != 0 or not summary_path.exists():
        return row | {"error": f"exit status {status}"}
    summary = json.loads(summary_path.read_text())
    seconds = {k: v for k, v in summary["seconds"].items() if k in STAGES}
    if name.startswith("pmatch") and (run / "matches.h5").exists():
        seconds["matching"] = round(pair_seconds(run / "matches.h5", run_pairs(run)), 1)
    truth = summary.get("ground_truth", {})
    return row | {
        "registered": summary["models"][0]["registered_images"], "pairs": summary["pairs"],
        "candidate_pairs": summary.get("screening", {}).get("candidate_pairs", summary["pairs"]),
        "verified_pairs": summary["verified_pairs"], "points": summary["models"][0]["points"],
        "track_length": summary["models"][0]["mean_track_length"],
        "reprojection_px": summary["models"][0]["mean_reprojection_error"],
        "median_rotation_deg": truth.get("median_rotation_error_deg"),
        **{k: round(v, 1) for k, v in truth.items() if k.startswith("auc@")},
        "seconds": seconds, "end_to_end_seconds": round(sum(seconds.values()), 1),
        "mapping_budget": summary.get("mapping_budget"), "screening": summary.get("screening")}


def command_for(name: str, images: Path, truth: Path, run: Path, top_k: int) -> list[str]:
    """The ``pmatch-sfm reconstruct`` command line of run ``name``."""
    method, _, variant = name.partition("-")
    pairing = "retrieval" if variant == "retrieval" else "exhaustive"
    command = [sys.executable, "-m", "pmatch_sfm.cli", "reconstruct", str(images), "-o", str(run),
               "--matcher", method, "--pairs", pairing, "--top-k", str(top_k), "--camera-mode", "single",
               "--camera-model", "PINHOLE", "--camera-params", intrinsics(truth), "--ground-truth", str(truth)]
    if variant == "screened":
        command.append("--screen-pairs")
    if method == "sift":  # COLMAP's own mapping, unchanged
        command += ["--mapping-budget", "off", "--max-reprojection-error", "4", "--no-final-adjustment"]
    elif variant == "exhaustive-no-budget":
        command += ["--mapping-budget", "off"]
    return command


def prepare(name: str, views: int, runs_dir: Path) -> None:
    """Seed a PMatch run with the matches of earlier runs; the no-budget run starts from the budget run."""
    run = runs_dir / f"{name}-{views}"
    if name == "pmatch-exhaustive-no-budget":
        source = runs_dir / f"pmatch-exhaustive-{views}"
        if source.exists() and not run.exists():
            shutil.copytree(source, run, ignore=shutil.ignore_patterns("sparse", "summary.json", "pictures"))
    elif name.startswith("pmatch"):
        seed_matches(run, sorted(runs_dir.glob("pmatch-*")))


def plot(rows: list[dict], path: Path) -> None:
    """Seconds per stage against the number of views, one panel per run kind."""
    plt = offscreen_pyplot()
    kinds = [k for k in RUNS if any(r["run"] == k and "seconds" in r for r in rows)]
    figure, axes = plt.subplots(1, len(kinds), figsize=(4 * len(kinds), 3.6), sharey=True, squeeze=False)
    for axis, kind in zip(axes[0], kinds, strict=True):
        mine = sorted((r for r in rows if r["run"] == kind and "seconds" in r), key=lambda r: r["views"])
        for colour, stage in enumerate(STAGES):
            values = [r["seconds"].get(stage, 0.0) for r in mine]
            if any(v > 0.5 for v in values):
                axis.plot([r["views"] for r in mine], values, marker="o", color=f"C{colour}", label=stage)
        axis.plot([r["views"] for r in mine], [r["end_to_end_seconds"] for r in mine], "k--", marker="s",
                  label="end to end")
        axis.set_title(kind, fontsize=10)
        axis.set_xlabel("views")
        axis.set_xticks(VIEWS)
        axis.set_yscale("log")
        axis.grid(alpha=0.3)
    axes[0][0].set_ylabel("seconds (log)")
    handles = {label: handle for axis in axes[0]
               for handle, label in zip(*axis.get_legend_handles_labels(), strict=True)}
    figure.legend(handles.values(), handles.keys(), fontsize=8, loc="lower center", ncol=len(handles))
    figure.subplots_adjust(bottom=0.3)
    figure.suptitle("reconstruct on the courtyard scene, 2-core CPU: seconds per stage", fontsize=11)
    save_figure(figure, path)


def markdown(rows: list[dict], command: str) -> str:
    """The results as tables."""
    lines = ["# Cost against scene size: PMatch and COLMAP SIFT", "", f"Command: `{command}`", "",
             "| run | views | registered | pairs (candidates) | median rot. err (deg) | AUC@5/10/20 | points | "
             + " | ".join(STAGES[2:]) + " | end to end (s) | peak MiB | host GFLOP/s |",
             "|---|---|---|---|---|---|---|" + "---|" * len(STAGES[2:]) + "---|---|---|"]
    for r in sorted(rows, key=lambda r: (r["views"], RUNS.index(r["run"]))):
        if "error" in r:
            lines.append(f"| {r['run']} | {r['views']} | {r['error']} |")
            continue
        rot = "-" if r["median_rotation_deg"] is None else f"{r['median_rotation_deg']:.3f}"
        lines.append(f"| {r['run']} | {r['views']} | {r['registered']}/{r['views']} | {r['pairs']} "
                     f"({r['candidate_pairs']}) | {rot} | {r.get('auc@5', '-')}/{r.get('auc@10', '-')}/"
                     f"{r.get('auc@20', '-')} | {r['points']} | "
                     + " | ".join(f"{r['seconds'].get(s, 0):.1f}" for s in STAGES[2:])
                     + f" | {r['end_to_end_seconds']:.1f} | {r['peak_memory_mib']} | {r.get('host_gflops', '-')} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("-o", "--output", type=Path, required=True)
    parser.add_argument("--views", type=int, nargs="+", default=list(VIEWS), choices=VIEWS)
    parser.add_argument("--runs", nargs="+", default=list(RUNS), choices=RUNS)
    parser.add_argument("--top-k", type=int, default=10, help="retrieval neighbours per image")
    parser.add_argument("--full-mapping-timeout", type=float, default=600.0,
                        help="seconds the no-budget mapping may take")
    args = parser.parse_args()
    args.output.mkdir(parents=True, exist_ok=True)
    results_path = args.output / "results.json"
    rows = json.loads(results_path.read_text()) if results_path.exists() else []
    scenes = write_scenes(args.output / "scenes", args.views)
    runs_dir = args.output / "runs"
    # SIFT first; then PMatch from the largest scene down (its pairs contain the smaller scenes'),
    # screened first (later runs reuse its pairs); the slow no-budget mappings last.
    order = sorted(((n, v) for n in args.runs for v in args.views),
                   key=lambda item: (item[0].startswith("pmatch") + item[0].endswith("no-budget"),
                                     -item[1] if item[0].startswith("pmatch") else item[1], RUNS.index(item[0])))
    for name, views in order:
        if any(r["run"] == name and r["views"] == views for r in rows):
            continue
        images, truth = scenes[views]
        prepare(name, views, runs_dir)
        run = runs_dir / f"{name}-{views}"
        timeout = args.full_mapping_timeout if name.endswith("no-budget") else None
        host = matmul_gflops(2)
        print(f"{name}, {views} views (host: {host:.0f} GFLOP/s) ...", flush=True)
        status, wall, peak = run_command(command_for(name, images, truth, run, args.top_k),
                                         args.output / "logs" / f"{name}-{views}.log", timeout)
        rows.append(row_of(run, name, views, status, wall, peak, host))
        print(json_text(rows[-1]), flush=True)
        write_json(results_path, rows)
        (args.output / "README.md").write_text(markdown(rows, " ".join(["python -m pipelines.benchmark_scale"]
                                                                         + sys.argv[1:])))
    plot(rows, args.output / "seconds_per_stage.png")


if __name__ == "__main__":
    main()
