"""What a user meets when things go wrong at the command line: one line, an exit code, a way on."""

import errno
import json
import os
import shutil
import signal

import cv2
import pytest

from pmatch_sfm.cli import main
from pmatch_sfm.matching import dense
from pmatch_sfm.model.spec import ModelSpec
from pmatch_sfm.sfm.reconstruct import reconstruct
from pmatch_sfm.sfm.reconstruct import stages as reconstruct_stages
from tests.sfm.conftest import Oracle


@pytest.fixture
def oracle_cli(scene_dir, monkeypatch):
    """``(image_dir, oracle)``: ``pmatch-sfm reconstruct`` matches with the scene's oracle instead of PMatch."""
    image_dir, _, oracle = scene_dir
    monkeypatch.setattr(reconstruct_stages, "LazyPMatch", lambda model, root, config: oracle)
    return image_dir, oracle


def one_line_error(capsys) -> str:
    """The error line of the last command: one, and no traceback (progress bars aside)."""
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.startswith("pmatch-sfm ")]
    assert len(lines) == 1 and "Traceback" not in err and 'File "' not in err, err
    return lines[0]


@pytest.mark.parametrize("output", ["file", "/dev/null", "file/below", "/sys/pmatch-out"])
def test_an_output_that_cannot_be_a_run_folder_is_a_usage_error(oracle_cli, tmp_path, capsys, output):
    image_dir, oracle = oracle_cli
    (tmp_path / "file").write_text("")
    target = output if output.startswith("/") else str(tmp_path / output)
    assert main(["reconstruct", str(image_dir), "-o", target]) == 2
    line = one_line_error(capsys)
    assert target in line and ("not a folder" in line or "cannot be written" in line)
    assert oracle.calls == 0


FINITE_CAMERA = "camera parameters must be finite and focal lengths positive"


@pytest.mark.parametrize("option, value, said", [("--camera-model", "FOO", "unknown camera model 'FOO'"),
                                                ("--camera-params", "1,2", "takes 4 parameters"),
                                                ("--ground-truth", "missing", "not a COLMAP model"),
                                                ("--pairs", "missing.txt", "pairs file not found"),
                                                ("--camera-params", "nan,640,320,240", FINITE_CAMERA),
                                                ("--camera-params", "0,320,240,0", FINITE_CAMERA),
                                                ("--ransac-max-error", "0", "ransac_max_error must be a positive"),
                                                ("--ransac-max-error", "nan", "ransac_max_error must be a positive"),
                                                ("--max-reprojection-error", "inf", "max_reprojection_error"),
                                                ("--cell-size", "inf", "cell_size must be a positive"),
                                                ("--top-k", "0", "top_k must be at least 1"),
                                                ("--window", "0", "window must be at least 1"),
                                                ("--min-inlier-share", "1.5", "min_inlier_share must be a share")])
def test_bad_arguments_are_rejected_before_any_matching(oracle_cli, tmp_path, capsys, option, value, said):
    image_dir, oracle = oracle_cli
    assert main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out"), option, value]) == 2
    assert said in one_line_error(capsys)
    assert oracle.calls == 0 and not (tmp_path / "out" / "matches.h5").exists()


def test_a_full_disk_before_matching_is_one_line_and_the_rerun_resumes(oracle_cli, tmp_path, capsys, monkeypatch):
    image_dir, oracle = oracle_cli
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage._replace(free=600_000))  # a 600 KB disk
    assert main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out")]) == 1
    line = one_line_error(capsys)
    assert "not enough free space" in line and "free some space, then rerun the same command" in line
    monkeypatch.undo()
    monkeypatch.setattr(reconstruct_stages, "LazyPMatch", lambda model, root, config: oracle)
    assert main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out")]) == 0


def test_a_disk_that_fills_up_while_writing_matches_is_one_line_and_keeps_the_pairs_written(oracle_cli, tmp_path,
                                                                                            capsys, monkeypatch):
    image_dir, oracle = oracle_cli
    write_group = dense.write_group

    def filling(f, *args, **kwargs):
        if len(f) >= 4:
            raise OSError(errno.ENOSPC, "No space left on device")
        write_group(f, *args, **kwargs)
    monkeypatch.setattr(dense, "write_group", filling)
    assert main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out")]) == 1
    assert "disk is full" in one_line_error(capsys)
    monkeypatch.setattr(dense, "write_group", write_group)
    before = oracle.calls
    assert main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out")]) == 0
    assert oracle.calls - before == 15 - 4


def test_a_full_disk_in_the_database_stage_is_one_line(oracle_cli, tmp_path, capsys, monkeypatch):
    image_dir, _ = oracle_cli

    def full(*args, **kwargs):
        raise RuntimeError("SQLite error [database.cc:123]: database or disk is full")
    monkeypatch.setattr(reconstruct_stages, "import_image_set", full)
    assert main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out")]) == 1
    assert "disk is full" in one_line_error(capsys)


@pytest.mark.parametrize("stage", ["matching", "mapping"])
def test_ctrl_c_at_any_stage_says_how_to_resume(oracle_cli, tmp_path, capsys, monkeypatch, stage):
    import pycolmap
    image_dir, _ = oracle_cli

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    if stage == "matching":
        monkeypatch.setattr(reconstruct_stages, "LazyPMatch", lambda model, root, config: interrupted)
    else:
        monkeypatch.setattr(pycolmap, "incremental_mapping", interrupted)
    assert main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out")]) == 130
    assert one_line_error(capsys).endswith("interrupted; rerun the same command to resume")
    assert not list((tmp_path / "out").glob(".mapping-*"))


def test_termination_during_mapping_leaves_no_temporary_folder(oracle_cli, tmp_path, capsys, monkeypatch):
    import pycolmap
    image_dir, _ = oracle_cli

    def terminated(database, image_root, scratch, **kwargs):
        assert os.path.isdir(scratch)
        os.kill(os.getpid(), signal.SIGTERM)
    monkeypatch.setattr(pycolmap, "incremental_mapping", terminated)
    assert main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out")]) == 130
    assert not list((tmp_path / "out").glob(".mapping-*"))


def test_a_temporary_mapping_folder_of_a_killed_run_is_removed_by_the_rerun(oracle_cli, tmp_path):
    image_dir, oracle = oracle_cli
    out = tmp_path / "out"
    (out / ".mapping-killed").mkdir(parents=True)
    (out / ".mapping-killed" / "0").mkdir()
    assert main(["reconstruct", str(image_dir), "-o", str(out)]) == 0
    assert not list(out.glob(".mapping-*"))


def test_export_names_the_missing_model_of_an_unfinished_run(scene_dir, tmp_path, capsys, monkeypatch):
    image_dir, _, oracle = scene_dir

    def stop(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(reconstruct_stages, "run_mapping", stop)
    with pytest.raises(KeyboardInterrupt):
        reconstruct(image_dir, tmp_path / "run", matcher=oracle)
    assert main(["export-mvs", str(tmp_path / "run"), "-o", str(tmp_path / "mvs")]) == 2
    line = one_line_error(capsys)
    assert "has no model yet" in line and str(tmp_path / "run" / "sparse" / "0") in line


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory, scene_views):
    """A reconstruct run folder of the rendered scene, and random PMatch weights."""
    from pmatch_sfm import PMatch
    from pmatch_sfm.synthetic.colmap_scenes import write_scene
    root = tmp_path_factory.mktemp("finished")
    image_dir, _ = write_scene(scene_views, root / "scene")
    names = sorted(p.name for p in image_dir.iterdir())
    reconstruct(image_dir, root / "run", matcher=Oracle(dict(zip(names, scene_views, strict=True))))
    queries = root / "queries"
    queries.mkdir()
    shutil.copyfile(image_dir / "view_01.jpg", queries / "q.jpg")
    weights = PMatch.from_preset("small").eval().save_checkpoint(root / "random.pth")
    return root, weights


def test_localize_takes_relative_paths_and_creates_its_output_folder(finished_run, monkeypatch, capsys):
    root, weights = finished_run
    monkeypatch.chdir(root)
    code = main(["localize", "--model", "run/sparse/0", "--images", "scene/images", "--queries", "queries",
                 "-o", "new/folder/poses.txt", "--top-k", "1", "--num-matches", "200", "--weights", str(weights)])
    assert code in (0, 1)  # random weights: localized or not, but run end to end
    assert "queries localized" in capsys.readouterr().out
    log = json.loads((root / "new" / "folder" / "poses.json").read_text())
    assert [entry["name"] for entry in log] == ["q.jpg"] and log[0]["retrieved"] == ["view_01.jpg"]


@pytest.mark.parametrize("name", ["points3D.bin", "images.bin"])
def test_localize_names_a_truncated_model_file_before_loading_weights(tmp_path, capsys, monkeypatch, name):
    from tests.conftest import textured_image, write_rig_model

    model = write_rig_model(tmp_path / "model")
    data = (model / name).read_bytes()
    (model / name).write_bytes(data[:len(data) // 2])
    for folder in ("images", "queries"):
        (tmp_path / folder).mkdir()
    cv2.imwrite(str(tmp_path / "queries" / "q.jpg"), textured_image(48, 64))
    loaded = []
    monkeypatch.setattr(ModelSpec, "load", lambda spec: loaded.append(spec))
    code = main(["localize", "--model", str(model), "--images", str(tmp_path / "images"),
                 "--queries", str(tmp_path / "queries"), "-o", str(tmp_path / "out" / "poses.txt")])
    assert code == 1
    assert f"{model / name} is truncated or damaged" in one_line_error(capsys)
    assert loaded == []


def test_images_over_the_pixel_limit_are_skipped_with_the_reason_and_the_run_goes_on(oracle_cli, tmp_path, caplog):
    import cv2

    from tests.conftest import textured_image
    from tests.crafted_images import png_claiming
    image_dir, _ = oracle_cli
    (image_dir / "big.png").write_bytes(png_claiming(50000, 50000))
    cv2.imwrite(str(image_dir / "over.png"), textured_image(300, 400))  # 0.12 MP; the views are 0.077 MP
    assert main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out"), "--max-image-pixels", "100000"]) == 0
    assert "skipping big.png: 50000x50000 pixels is over the limit of 0.1 MP (--max-image-pixels)" in caplog.text
    assert "skipping over.png: 400x300 pixels is over the limit of 0.1 MP (--max-image-pixels)" in caplog.text
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert sorted(summary["skipped_images"]) == ["big.png", "over.png"] and summary["registered_images"] == 6


@pytest.mark.parametrize("below", ["", "sub"])
def test_a_dangling_symbolic_link_as_output_folder_is_named(oracle_cli, tmp_path, capsys, below):
    image_dir, oracle = oracle_cli
    (tmp_path / "link").symlink_to(tmp_path / "gone")
    target = tmp_path / "link" / below
    assert main(["reconstruct", str(image_dir), "-o", str(target)]) == 2
    line = one_line_error(capsys)
    assert f"{tmp_path / 'link'} is a dangling symbolic link (to {tmp_path / 'gone'}, which does not exist); " \
           "remove it or choose another folder" in line
    assert oracle.calls == 0


@pytest.mark.parametrize("content, said", [
    (b"view_00.jpg view_00.jpg\n", "lists only self-pairs (an image with itself), which are dropped"),
    ("view_00.jpg caf\xe9.jpg\n".encode("latin-1"), "is not UTF-8 text (invalid byte at offset 15); save it as UTF-8"),
])
def test_a_pairs_file_without_usable_pairs_is_named(oracle_cli, tmp_path, capsys, content, said):
    image_dir, oracle = oracle_cli
    pairs = tmp_path / "pairs.txt"
    pairs.write_bytes(content)
    assert main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out"), "--pairs", str(pairs)]) == 2
    assert f"the pairs file {pairs} {said}" in one_line_error(capsys)
    assert oracle.calls == 0


@pytest.mark.parametrize("device, said", [("foo", "unknown device 'foo'; use cpu, cuda, cuda:N or mps"),
                                          ("cuda", "--device cuda: CUDA is not available on this machine")])
def test_a_device_this_machine_lacks_is_refused_before_any_stage(oracle_cli, tmp_path, capsys, monkeypatch,
                                                                 device, said):
    import torch
    image_dir, oracle = oracle_cli
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert main(["reconstruct", str(image_dir), "-o", str(tmp_path / "out"), "--device", device]) == 2
    assert said in one_line_error(capsys)
    assert oracle.calls == 0 and not (tmp_path / "out" / "stages.json").exists()
