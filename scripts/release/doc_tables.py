"""Regenerate the documents' results tables from the benchmark runs they cite.

    python scripts/release/doc_tables.py          # rewrite the generated blocks in place
    python scripts/release/doc_tables.py --check  # exit 1 where a block differs from its sources

A generated table sits between two HTML comments that name its source files, relative to the
repository root::

    <!-- table: benchmark_results/RUN/benchmark.json [more sources] -->
    | ... |
    <!-- end table -->

and a command's saved output between ``<!-- output: benchmark_results/RUN/output.txt -->`` and
``<!-- end output -->`` (written as a fenced code block). Each table of :data:`TABLES` is known
by its document and its sources; a marker that names other sources, or a registered table
without its marker, is an error, so that a table cannot silently stop being generated. Numbers
are formatted as the tables show them; the rows come from the JSON alone.
"""

from __future__ import annotations

import argparse
import difflib
import json
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

README = "README.md"
MODEL_CARD = "pmatch_sfm/weights/MODEL_CARD.md"
DOCUMENTS = (README, MODEL_CARD)

SFM_RUN = "benchmark_results/sfm_2026-12-22/benchmark.json"
FIRST_RUN = "benchmark_results/first_run_2026-12-22/summary.json"
FIRST_RUN_OUTPUT = "benchmark_results/first_run_2026-12-22/output.txt"
SELECTION_RUN = "benchmark_results/selection_2026-12-20/benchmark.json"
SELECTION_POSE100 = "benchmark_results/selection_2026-12-20/pose100/benchmark.json"

BLOCK = re.compile(r"<!-- (?P<kind>table|output): (?P<sources>[^>]*?) -->\n(?P<body>.*?)<!-- end (?P=kind) -->\n",
                   re.DOTALL)
SCENE_LABELS = {"example": "bundled scene", "room": "room", "planes": "planes", "pyrender": "pyrender courtyard"}


class DocTableError(ValueError):
    """A document's markers do not match the registered tables, or a source lacks a row."""


@dataclass(frozen=True)
class Table:
    """One generated table: where it is, what it is made from and how.

    Attributes:
        document: path of the markdown file, relative to the repository root.
        sources: the JSON files the marker names, in its order.
        build: turns the loaded sources (in the same order) into the table's lines.
    """

    document: str
    sources: tuple[str, ...]
    build: Callable[..., list[str]]


# ----------------------------------------------------------------------------- formatting


def run_setting(run: dict, name: str) -> object:
    """A setting of a benchmark run: its ``config`` (typed) or, in runs made before it had one, its ``arguments``."""
    return run["config"][name] if "config" in run else run["arguments"].get(name)


def pct(value: float) -> str:
    """A percentage or an AUC with one decimal, as the tables show them."""
    return f"{value:.1f}"


def degrees(value: float) -> str:
    """A rotation error in degrees with three decimals."""
    return f"{value:.3f}"


def count(value: int) -> str:
    """A count with thousands separators."""
    return f"{value:,}"


def joined(values: Sequence[float], fmt: Callable[[float], str] = pct) -> str:
    """Several values of one row cell, ``a / b / c``."""
    return " / ".join(fmt(v) for v in values)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """The lines of a markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def met(ok: bool) -> str:
    """The verdict of an accuracy target."""
    return "met" if ok else "not met"


# ----------------------------------------------------------------------------- reading runs


def result(run: dict, suite: str, **keys: str) -> dict:
    """The one row of a benchmark run's suite whose fields equal ``keys``."""
    rows = [row for row in run["results"].get(suite, []) if all(row.get(k) == v for k, v in keys.items())]
    if len(rows) != 1:
        raise DocTableError(f"{len(rows)} rows of suite {suite!r} match {keys}, expected one")
    return rows[0]


def sfm_from_summary(summary: dict) -> dict:
    """A ``summary.json`` of ``pmatch-sfm reconstruct --ground-truth`` as a row of the SfM suite."""
    model, truth = summary["models"][0], summary["ground_truth"]
    return {"registered": f"{model['registered_images']}/{summary['images']}",
            "median_rotation_deg": truth["median_rotation_error_deg"], "auc@5": truth["auc@5"],
            "points": model["points"]}


def sfm_scenes(run: dict) -> list[str]:
    """The scenes of a run's SfM suite, in its order."""
    return list(dict.fromkeys(row["scene"] for row in run["results"]["sfm"]))


def views(row: dict) -> int:
    """The number of images of an SfM row's scene."""
    return int(str(row["registered"]).split("/")[1])


def all_registered(row: dict) -> bool:
    """Whether an SfM row registered every image of its scene."""
    registered, total = str(row["registered"]).split("/")
    return registered == total


# ----------------------------------------------------------------------------- the tables


def readme_results(sfm_run: dict, first_run: dict) -> list[str]:
    """The README's results table: each SfM scene, PMatch against COLMAP SIFT.

    PMatch's bundled-scene row is the README's first command (its ``summary.json``), so that the
    README quotes one run of that scene; every other cell is the SfM benchmark run.
    """
    rows = []
    for scene in sfm_scenes(sfm_run):
        pmatch = sfm_from_summary(first_run) if scene == "example" else result(sfm_run, "sfm", scene=scene,
                                                                                method="pmatch")
        sift = result(sfm_run, "sfm", scene=scene, method="sift")
        rows.append([f"{SCENE_LABELS.get(scene, scene)} ({views(pmatch)} views)",
                     f"{degrees(pmatch['median_rotation_deg'])} deg, {pct(pmatch['auc@5'])}",
                     f"{degrees(sift['median_rotation_deg'])} deg, {pct(sift['auc@5'])}",
                     f"{count(pmatch['points'])} / {count(sift['points'])}"])
    header = ["scene", "PMatch `small-v0.10`: median rotation error, pose AUC@5", "COLMAP SIFT", "PMatch / SIFT points"]
    return markdown_table(header, rows)


def model_card_results(selection_run: dict, pose100: dict, sfm_run: dict, first_run: dict) -> list[str]:
    """The model card's results table: the pair suites of one run, the SfM scenes, the targets."""
    real = {method: {pair: result(selection_run, "real", method=method, pair=pair)
                     for pair in ("motorcycle", "graf1-graf3")} for method in ("pmatch", "sift")}
    homography = {m: result(selection_run, "homography", method=m) for m in ("pmatch", "sift")}
    pose = {m: result(selection_run, "pose", method=m) for m in ("pmatch", "sift")}
    pose_100 = {m: result(pose100, "pose", method=m) for m in ("pmatch", "sift")}
    example = {"pmatch": sfm_from_summary(first_run), "sift": result(sfm_run, "sfm", scene="example", method="sift")}
    others = [s for s in sfm_scenes(sfm_run) if s != "example"]
    scenes = {m: [result(sfm_run, "sfm", scene=s, method=m) for s in others] for m in ("pmatch", "sift")}
    quick = run_setting(selection_run, "quick") in (True, "True")

    moto, graf = real["pmatch"]["motorcycle"], real["pmatch"]["graf1-graf3"]
    aucs = ("auc@5", "auc@10", "auc@20")
    rows = [
        ["Middlebury motorcycle: % of matches within 1 / 3 px",
         *(joined([real[m]["motorcycle"][k] for k in ("@1px", "@3px")]) for m in ("pmatch", "sift")),
         f">= 60 / >= 90 ({met(moto['@1px'] >= 60 and moto['@3px'] >= 90)})"],
        ["motorcycle: % within 3 px near / away from depth edges",
         *(joined([real[m]["motorcycle"][k] for k in ("@3px_near_edges", "@3px_off_edges")])
           for m in ("pmatch", "sift")),
         f">= 85 near edges ({met(moto['@3px_near_edges'] >= 85)})"],
        ["motorcycle: dense PCK@3 of the warp", pct(moto["dense_pck3px"]), "-", "-"],
        ["graf1 -> graf3: corner error",
         *(f"{real[m]['graf1-graf3']['corner_error_px']:.2f} px" for m in ("pmatch", "sift")),
         f"< 2 px ({met(graf['corner_error_px'] < 2)})"],
        [f"synthetic homographies, {homography['pmatch'].get('pairs', 6 if quick else 30)} pairs: AUC@3 / 5 / 10",
         *(joined([homography[m][k] for k in ("auc@3", "auc@5", "auc@10")]) for m in ("pmatch", "sift")),
         f"AUC@3 >= SIFT's ({met(homography['pmatch']['auc@3'] >= homography['sift']['auc@3'])})"],
    ]
    for label, run, suite in (("40", selection_run, pose), ("100", pose100, pose_100)):
        pairs = str(run_setting(run, "pose_pairs"))
        if pairs != label:
            raise DocTableError(f"pose run has {pairs} pairs, the table expects {label}")
        rows.append([f"rendered pose, {pairs} pairs: AUC@5 / 10 / 20",
                     *(joined([suite[m][k] for k in aucs]) for m in ("pmatch", "sift")),
                     f">= SIFT's ({met(all(suite['pmatch'][k] >= suite['sift'][k] for k in aucs))})"])
        if label == "40":
            rows.append([f"rendered pose, {pairs} pairs: % of matches within 1 px of their epipolar line",
                         *(pct(suite[m]["sampson_@1px"]) for m in ("pmatch", "sift")), "-"])
    ex = example["pmatch"]
    rows.append([f"SfM, bundled scene ({views(ex)} views): median rotation error, pose AUC@5",
                 *(f"{degrees(example[m]['median_rotation_deg'])} deg, {pct(example[m]['auc@5'])}"
                   for m in ("pmatch", "sift")),
                 f"all registered, < 0.5 deg ({met(all_registered(ex) and ex['median_rotation_deg'] < 0.5)})"])
    rows.append(["SfM, " + " / ".join(SCENE_LABELS.get(s, s) for s in others) + ": median rotation error",
                 *(joined([r["median_rotation_deg"] for r in scenes[m]], degrees) + " deg" for m in ("pmatch", "sift")),
                 "-"])
    return markdown_table(["benchmark", "`small-v0.10`", "COLMAP SIFT", "target"], rows)


TABLES: tuple[Table, ...] = (
    Table(README, (SFM_RUN, FIRST_RUN), readme_results),
    Table(MODEL_CARD, (SELECTION_RUN, SELECTION_POSE100, SFM_RUN, FIRST_RUN), model_card_results),
)

# Saved command output shown verbatim: document -> source file.
OUTPUTS: tuple[tuple[str, str], ...] = ((README, FIRST_RUN_OUTPUT),)


# ----------------------------------------------------------------------------- rewriting


def _read_json(root: Path, source: str) -> dict:
    path = root / source
    if not path.is_file():
        raise DocTableError(f"source {source} does not exist")
    return json.loads(path.read_text(encoding="utf-8"))


def render(document: str, text: str, root: Path = ROOT) -> str:
    """``text`` of ``document`` with every generated block rebuilt from its sources under ``root``.

    Raises:
        DocTableError: a marker names sources that no registered table of this document has, a
            registered table or output has no marker, or a source is missing or lacks a row.
    """
    tables = {t.sources: t for t in TABLES if t.document == document}
    outputs = {(source,) for doc, source in OUTPUTS if doc == document}
    seen: set[tuple[str, tuple[str, ...]]] = set()

    def rebuild(match: re.Match) -> str:
        kind, sources = match["kind"], tuple(match["sources"].split())
        seen.add((kind, sources))
        if kind == "output":
            if sources not in outputs:
                raise DocTableError(f"{document}: no registered output for {' '.join(sources)}")
            path = root / sources[0]
            if not path.is_file():
                raise DocTableError(f"source {sources[0]} does not exist")
            body = "```\n" + path.read_text(encoding="utf-8").rstrip("\n") + "\n```\n"
        else:
            if sources not in tables:
                raise DocTableError(f"{document}: no registered table for {' '.join(sources)}")
            body = "\n".join(tables[sources].build(*(_read_json(root, s) for s in sources))) + "\n"
        return f"<!-- {kind}: {' '.join(sources)} -->\n{body}<!-- end {kind} -->\n"

    new = BLOCK.sub(rebuild, text)
    missing = [("table", s) for s in tables if ("table", s) not in seen]
    missing += [("output", s) for s in outputs if ("output", s) not in seen]
    if missing:
        names = ", ".join(f"{kind} of {' '.join(sources)}" for kind, sources in missing)
        raise DocTableError(f"{document}: no marker for the generated {names}")
    return new


def differences(root: Path = ROOT, documents: Sequence[str] = DOCUMENTS) -> dict[str, str]:
    """Unified diffs of the documents whose generated blocks differ from their sources (empty: none)."""
    diffs = {}
    for document in documents:
        text = (root / document).read_text(encoding="utf-8")
        new = render(document, text, root)
        if new != text:
            diffs[document] = "".join(difflib.unified_diff(
                text.splitlines(keepends=True), new.splitlines(keepends=True),
                f"{document} (now)", f"{document} (generated)"))
    return diffs


def rewrite(root: Path = ROOT, documents: Sequence[str] = DOCUMENTS) -> list[str]:
    """Rewrite the documents' generated blocks in place; returns the documents that changed."""
    changed = []
    for document in documents:
        path = root / document
        text = path.read_text(encoding="utf-8")
        new = render(document, text, root)
        if new != text:
            path.write_text(new, encoding="utf-8")
            changed.append(document)
    return changed


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: rewrite the tables, or with ``--check`` report differences (exit 1)."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="change nothing; exit 1 if a generated block differs")
    parser.add_argument("--root", type=Path, default=ROOT, help="repository root (default: this script's)")
    args = parser.parse_args(argv)
    try:
        if args.check:
            diffs = differences(args.root)
            for diff in diffs.values():
                sys.stdout.write(diff)
            if diffs:
                print(f"generated blocks differ from their sources in {', '.join(diffs)}; "
                      "run python scripts/release/doc_tables.py", file=sys.stderr)
            return 1 if diffs else 0
        for document in rewrite(args.root):
            print(f"rewrote {document}")
        return 0
    except DocTableError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
