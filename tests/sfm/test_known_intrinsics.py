"""Given intrinsics stay exactly as given in every model, for PMatch-style matches and for SIFT."""

import json

import pycolmap
import pytest

from pmatch_sfm.cli import build_parser, main
from pmatch_sfm.cli.options import command_config
from pmatch_sfm.cli.summaries import intrinsics_line
from pmatch_sfm.sfm.image_set import CameraConfig
from pmatch_sfm.sfm.mapping import INTRINSICS, MappingConfig, parse_intrinsics_groups
from pmatch_sfm.sfm.reconstruct import ReconstructConfig, reconstruct


def true_pinhole(truth) -> list[float]:
    """The ground truth's one set of PINHOLE parameters (every view shares it)."""
    params = {tuple(c.params) for c in pycolmap.Reconstruction(str(truth)).cameras.values()}
    assert len(params) == 1
    return list(params.pop())


def known_camera(params: list[float]) -> CameraConfig:
    return CameraConfig(mode="single", model="PINHOLE", params=",".join(f"{p:.17g}" for p in params))


def model_params(output) -> list[list[float]]:
    """The camera parameters of every model written under ``output/sparse``."""
    return [list(c.params) for folder in sorted((output / "sparse").iterdir()) if folder.is_dir()
            for c in pycolmap.Reconstruction(str(folder)).cameras.values()]


@pytest.mark.parametrize("mapper", ["incremental", "global"])
def test_given_intrinsics_are_held_exactly_and_recorded(scene_dir, tmp_path, mapper):
    image_dir, truth, oracle = scene_dir
    params = true_pinhole(truth)
    config = ReconstructConfig(camera=known_camera(params), mapping=MappingConfig(mapper=mapper))
    summary = reconstruct(image_dir, tmp_path / "out", config, ground_truth=truth, matcher=oracle)
    assert summary.registered_images == 6
    assert all(p == params for p in model_params(tmp_path / "out"))
    assert summary.intrinsics == {"given": True, "refined": [], "fixed": list(INTRINSICS)}
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["intrinsics"]["refined"] == []
    assert summary.ground_truth["median_rotation_error_deg"] < 0.1


def test_refined_on_request_and_when_not_given(scene_dir, tmp_path):
    image_dir, truth, oracle = scene_dir
    params = true_pinhole(truth)
    asked = ReconstructConfig(camera=known_camera(params), mapping=MappingConfig(refine_intrinsics=("focal",)))
    summary = reconstruct(image_dir, tmp_path / "focal", asked, matcher=oracle)
    (fx, fy, cx, cy), = model_params(tmp_path / "focal")
    assert (fx, fy) != tuple(params[:2]) and (cx, cy) == tuple(params[2:])  # focal moved, centre fixed
    assert summary.intrinsics == {"given": True, "refined": ["focal"], "fixed": ["principal-point", "extra"]}
    guessed = reconstruct(image_dir, tmp_path / "guessed", matcher=oracle)  # no intrinsics given: as COLMAP
    assert guessed.intrinsics == {"given": False, "refined": ["focal", "extra"], "fixed": ["principal-point"]}


def test_sift_keeps_given_intrinsics_too(scene_dir, tmp_path):
    image_dir, truth, _ = scene_dir
    params = true_pinhole(truth)
    config = ReconstructConfig(matcher="sift", camera=known_camera(params))
    summary = reconstruct(image_dir, tmp_path / "sift", config)
    assert summary.registered_images >= 4
    assert all(p == params for p in model_params(tmp_path / "sift"))


def test_refine_intrinsics_option(capsys):
    def parse(*options):
        return command_config(build_parser().parse_args(["reconstruct", "images", "-o", "out", *options]))
    assert parse().mapping.refine_intrinsics is None
    assert parse("--refine-intrinsics", "focal,extra").mapping.refine_intrinsics == ("focal", "extra")
    assert parse_intrinsics_groups("all") == INTRINSICS and parse_intrinsics_groups("none") == ()
    with pytest.raises(SystemExit):
        parse("--refine-intrinsics", "focus")
    assert "focal, principal-point, extra" in capsys.readouterr().err
    with pytest.raises(ValueError, match="is not one of"):
        MappingConfig(refine_intrinsics=("skew",))
    assert MappingConfig(refine_intrinsics=("extra", "focal")).refined_intrinsics() == ("focal", "extra")


def test_summary_line_says_what_was_fixed():
    assert intrinsics_line({"given": True, "refined": [], "fixed": list(INTRINSICS)}) == "intrinsics: given, held fixed"
    line = intrinsics_line({"given": False, "refined": ["focal", "extra"], "fixed": ["principal-point"]})
    assert line == "intrinsics: initialised from EXIF or the image size; refined: focal, extra, principal-point fixed"


def test_cli_prints_the_intrinsics_line(scene_dir, tmp_path, capsys):
    image_dir, truth, _ = scene_dir
    params = ",".join(f"{p:.17g}" for p in true_pinhole(truth))
    code = main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out"), "--matcher", "sift",
                 "--camera-mode", "single", "--camera-model", "PINHOLE", "--camera-params", params])
    assert code == 0
    assert "intrinsics: given, held fixed" in capsys.readouterr().out
    assert model_params(tmp_path / "out")[0] == [float(p) for p in params.split(",")]
