"""Speed, peak memory, parameters and FLOPs of the PMatch presets on this machine.

Each preset runs in its own subprocess (so peak memory is its own), on one symmetric pair
(both directions in one batch) of random images at the given size, through ``PMatch.forward``
at that working size. Reported per preset: median seconds per pair over ``--repeats`` runs after
one warm-up, peak resident memory of the process and its increase over the state after building
the model, parameter count, FLOPs of one pair (matmuls and convolutions, counted by
``torch.utils.flop_counter``), and the share of time in each stage. The table ends with the
ratio of every preset's time to the fastest one.

A preset may carry field overrides, ``PRESET:FIELD=VALUE[,FIELD=VALUE]`` (values as JSON), e.g.
``official:reverse_pass="shared"``: the official layout with one pass through L for both
directions instead of the release's second, swapped pass.

    python -m pipelines.benchmark_speed                      # small and official at 480x640
    python -m pipelines.benchmark_speed --presets official 'official:reverse_pass="shared"'
    python -m pipelines.benchmark_speed --presets small --repeats 10 --output speed.json

``--official-settings`` times ``PMatch.match`` instead (resizing, both directions, the upsample
pass and the post-processing) of the official preset with each named inference setting on a real
pair (default: the bundled coffee pair), so that the settings' costs compare in one run:

    python -m pipelines.benchmark_speed --official-settings megadepth scannet any-size
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

from pmatch_sfm.strict_json import json_text, write_json

EXAMPLE_PAIR = Path(__file__).resolve().parents[1] / "examples" / "pair"
STAGES = ("encoder", "pmim_transformer", "matching_transformer", "global_matcher",
          "refiners.8", "refiners.4", "refiners.2", "refiners.1")


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _timed_stages(model: torch.nn.Module) -> dict[str, float]:
    """Accumulate wall time per stage through forward hooks; returns the live dict."""
    totals = dict.fromkeys(STAGES + ("global_matcher.embeddings",), 0.0)
    for name in STAGES:
        module = model.get_submodule(name)
        module.register_forward_pre_hook(lambda m, a, n=name: totals.__setitem__(f"_{n}", time.perf_counter()))
        module.register_forward_hook(
            lambda m, a, o, n=name: totals.__setitem__(n, totals[n] + time.perf_counter() - totals[f"_{n}"]))
    matcher = model.global_matcher
    embeddings = matcher.embeddings

    def timed_embeddings(*args, **kwargs):
        start = time.perf_counter()
        out = embeddings(*args, **kwargs)
        totals["global_matcher.embeddings"] += time.perf_counter() - start
        return out

    matcher.embeddings = timed_embeddings
    return totals


def build_config(spec: str):
    """The config of ``PRESET[:FIELD=VALUE,...]`` (top-level fields, JSON values)."""
    import dataclasses

    from pmatch_sfm.model.config import get_preset

    name, _, overrides = spec.partition(":")
    changes = {}
    for item in filter(None, overrides.split(",")):
        field, _, value = item.partition("=")
        changes[field] = json.loads(value)
    return dataclasses.replace(get_preset(name), **changes)


def run_worker(preset: str, height: int, width: int, repeats: int) -> dict:
    """Measure one preset (with overrides, see :func:`build_config`) in this process."""
    from torch.utils.flop_counter import FlopCounterMode

    from pmatch_sfm import PMatch

    torch.manual_seed(0)
    model = PMatch(build_config(preset)).eval()
    image0, image1 = torch.rand(2, 1, 3, height, width)
    rss_model = _peak_rss_mib()
    with torch.inference_mode():
        model(image0, image1, symmetric=True)  # warm-up
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            model(image0, image1, symmetric=True)
            times.append(time.perf_counter() - start)
        peak = _peak_rss_mib()
        stages = _timed_stages(model)
        start = time.perf_counter()
        model(image0, image1, symmetric=True)
        total = time.perf_counter() - start
        shares = {k: v / total for k, v in stages.items() if not k.startswith("_")}
        counter = FlopCounterMode(display=False)
        with counter:
            model(image0, image1, symmetric=True)
    shares["other"] = 1.0 - sum(shares.values())
    return {
        "preset": preset,
        "seconds_per_pair": statistics.median(times),
        "seconds_all": times,
        "peak_rss_mib": peak,
        "peak_rss_increase_mib": peak - rss_model,
        "parameters": sum(p.numel() for p in model.parameters()),
        "gflops_per_pair": counter.get_total_flops() / 1e9,
        "stage_share": shares,
    }


def run_match_worker(settings: str, image0: Path, image1: Path, repeats: int) -> dict:
    """Time ``match()`` of the official preset with the named settings (random weights) on a pair."""
    from pmatch_sfm import PMatch
    from pmatch_sfm.images import load_image
    from pmatch_sfm.model.config import get_preset, with_official_settings

    torch.manual_seed(0)
    model = PMatch(with_official_settings(get_preset("official"), settings)).eval()
    rgb0, rgb1 = load_image(image0), load_image(image1)
    rss_model = _peak_rss_mib()
    result = model.match(rgb0, rgb1)  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        model.match(rgb0, rgb1)
        times.append(time.perf_counter() - start)
    peak = _peak_rss_mib()
    return {"settings": settings, "seconds_per_pair": statistics.median(times), "seconds_all": times,
            "peak_rss_mib": peak, "peak_rss_increase_mib": peak - rss_model,
            "output_grid": [list(result.warp0to1.shape[1:3]), list(result.warp1to0.shape[1:3])],
            "image_sizes": [list(result.size0), list(result.size1)]}


def _timing_table(title: str, columns: list[str], rows: list[list[str]]) -> list[str]:
    """A markdown table under a title line naming the threads and the processor."""
    lines = [f"{title}, {torch.get_num_threads()} threads, {platform.processor() or platform.machine()}", "",
             "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def settings_to_markdown(results: list[dict], image0: Path, image1: Path) -> str:
    fastest = min(r["seconds_per_pair"] for r in results)
    rows = [[r["settings"], f"{r['seconds_per_pair']:.2f}", f"{r['seconds_per_pair'] / fastest:.2f}",
             f"{r['peak_rss_mib']:.0f} (+{r['peak_rss_increase_mib']:.0f})",
             ", ".join("x".join(map(str, g)) for g in r["output_grid"])] for r in results]
    return "\n".join(_timing_table(
        f"official preset, match() of {image0.name} / {image1.name} (sizes {results[0]['image_sizes']}), symmetric",
        ["settings", "s / pair", "x fastest", "peak RSS MiB (+ over model)", "output grid (image 0, image 1)"], rows))


def to_markdown(results: list[dict], height: int, width: int) -> str:
    fastest = min(r["seconds_per_pair"] for r in results)
    rows = [[r["preset"], f"{r['seconds_per_pair']:.3f}", f"{r['seconds_per_pair'] / fastest:.1f}",
             f"{r['peak_rss_mib']:.0f} (+{r['peak_rss_increase_mib']:.0f})", f"{r['parameters']:,}",
             f"{r['gflops_per_pair']:.1f}"] for r in results]
    lines = _timing_table(f"Symmetric pair at {height}x{width}",
                          ["preset", "s / pair", "x fastest", "peak RSS MiB (+ over model)", "parameters",
                           "GFLOPs / pair"], rows)
    lines += ["", "Share of time per stage:", "",
              "| preset | " + " | ".join(results[0]["stage_share"]) + " |",
              "|---|" + "---|" * len(results[0]["stage_share"])]
    for r in results:
        lines.append(f"| {r['preset']} | " + " | ".join(f"{v:.0%}" for v in r["stage_share"].values()) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=["small", "official"])
    parser.add_argument("--size", nargs=2, type=int, default=[480, 640], metavar=("H", "W"))
    parser.add_argument("--official-settings", nargs="+", metavar="NAME",
                        help="time match() of the official preset with these inference settings instead")
    parser.add_argument("--pair", nargs=2, type=Path, default=[EXAMPLE_PAIR / "coffee_0.jpg",
                                                              EXAMPLE_PAIR / "coffee_1.jpg"],
                        metavar=("IMAGE0", "IMAGE1"), help="the pair of --official-settings")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--output", type=Path, help="write the results as JSON (and .md beside it)")
    parser.add_argument("--worker", help=argparse.SUPPRESS)
    parser.add_argument("--match-worker", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    height, width = args.size
    if args.worker:
        print(json_text(run_worker(args.worker, height, width, args.repeats)))
        return []
    if args.match_worker:
        print(json_text(run_match_worker(args.match_worker, *args.pair, args.repeats)))
        return []
    common = ["--size", str(height), str(width), "--repeats", str(args.repeats), "--pair", *map(str, args.pair)]
    jobs = ([("--match-worker", name) for name in args.official_settings] if args.official_settings
            else [("--worker", preset) for preset in args.presets])
    results = []
    for flag, name in jobs:
        cmd = [sys.executable, "-m", "pipelines.benchmark_speed", flag, name, *common]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
        results.append(json.loads(out.strip().splitlines()[-1]))
        print(f"{name}: {results[-1]['seconds_per_pair']:.3f} s per pair", file=sys.stderr)
    table = (settings_to_markdown(results, *args.pair) if args.official_settings
             else to_markdown(results, height, width))
    print(table)
    if args.output:
        record = {"torch": torch.__version__, "machine": platform.platform(),
                  "threads": torch.get_num_threads(), "size": [height, width], "results": results}
        write_json(args.output, record)
        args.output.with_suffix(".md").write_text(table + "\n")
    return results


if __name__ == "__main__":
    main()
