"""Trim the official-parity fixture (the authors' outputs for synthetic weights) to what the tests read.

The full fixture holds every dense map at full resolution (about 20 MB). The parity test needs the
inputs, the weight checksums, and each stored stage at a resolution that still covers the whole
map: full maps at strides 8 and 4, every 2nd pixel at stride 2, every 4th at stride 1, and a 4 x 6
subset of the 16 x 21 probe positions (the per-channel sums cover every position).

    python -m scripts.release.trim_official_parity FIXTURE_DIR tests/data/official_parity
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pmatch_sfm.strict_json import write_json

PROBES = ("encoder_s8", "encoder_s4", "encoder_s2", "transformer_T_in", "transformer_T_out",
          "transformer_L_out_query", "transformer_L_out_support", "gp_embedding")
PROBE_GRIDS = {"encoder_s8": "60x80", "encoder_s4": "120x160", "encoder_s2": "240x320"}
PROBE_ROWS, PROBE_COLS = slice(None, None, 4), slice(None, None, 4)
FULL_MAPS = ("coarse_warp", "coarse_certainty_logit", "refiner_s8_displacement", "refiner_s8_certainty_delta",
             "refiner_s4_displacement", "refiner_s4_certainty_delta", "warp_s8", "certainty_logit_s8",
             "warp_s4", "certainty_logit_s4")
SUBSAMPLED_MAPS = {"warp_s2": 2, "certainty_logit_s2": 2, "warp_s1": 4, "certainty_logit_s1": 4}
MATCH_CERTAINTY_STEP = 4
SIM_ROWS = slice(None, None, 4)


def trim(source: Path, target: Path) -> None:
    """Write ``inputs.npz``, ``reference.npz`` and ``weights.json`` of the trimmed fixture into ``target``."""
    inputs = np.load(source / "inputs.npz")
    outputs = np.load(source / "official_outputs.npz")
    probes = np.load(source / "official_intermediates.npz")
    target.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(target / "inputs.npz", image_u8=inputs["image_u8"])

    reference: dict[str, np.ndarray] = {}
    for name in PROBES:
        grid = PROBE_GRIDS.get(name, "60x80")
        reference[f"{name}_probe"] = probes[f"{name}_probe"][:, :, PROBE_ROWS][:, :, :, PROBE_COLS]
        reference[f"{name}_chan_sum"] = probes[f"{name}_chan_sum"]
        reference[f"{name}_chan_sumsq"] = probes[f"{name}_chan_sumsq"]
        reference[f"probe_rows_{grid}"] = probes[f"probe_rows_{grid}"][PROBE_ROWS]
        reference[f"probe_cols_{grid}"] = probes[f"probe_cols_{grid}"][PROBE_COLS]
    reference["sim_row_index"] = probes["sim_row_index"][SIM_ROWS]
    reference["sim_rows"] = probes["sim_rows"][:, SIM_ROWS]
    for name in ("sim_row_max", "sim_row_logsumexp", "sim_row_argmax", "sim_col_logsumexp", "sim_sum", "sim_sumsq"):
        reference[name] = probes[name]
    for name in FULL_MAPS:
        reference[name] = outputs[name]
    for name, step in SUBSAMPLED_MAPS.items():
        reference[name] = outputs[name][..., ::step, ::step]
    reference["match_certainty"] = outputs["match_certainty"][::MATCH_CERTAINTY_STEP, ::MATCH_CERTAINTY_STEP]
    np.savez_compressed(target / "reference.npz", **reference)

    checksums = json.loads((source / "weights_checksums.json").read_text())
    kept = ("shape", "sha256", "sum", "sumsq")
    weights = {"gains": checksums["gains"], "total": checksums["total"],
               "tensors": {name: {k: info[k] for k in kept} for name, info in checksums["tensors"].items()}}
    write_json(target / "weights.json", weights, indent=0)


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("source", type=Path, help="folder of the full fixture (inputs.npz, official_*.npz, ...)")
    parser.add_argument("target", type=Path, help="folder to write the trimmed fixture into")
    args = parser.parse_args(argv)
    trim(args.source, args.target)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
