"""No command writes into, or deletes from, a folder it was given as input; runs never overlap."""

import hashlib
import shutil
from pathlib import Path

import pytest

from pmatch_sfm.cli import main
from pmatch_sfm.errors import CommandFailure
from pmatch_sfm.sfm.reconstruct import stages as reconstruct_stages
from pmatch_sfm.storage import LOCK_FILE, check_output_avoids_inputs, folder_lock
from tests.sfm.test_cli_failures import one_line_error


def checksums(*folders: Path) -> dict[Path, str]:
    """The content hash of every file under ``folders``."""
    return {p: hashlib.sha256(p.read_bytes()).hexdigest() for folder in folders for p in sorted(folder.rglob("*"))
            if p.is_file()}


def unchanged(before: dict[Path, str]) -> bool:
    """Whether every file of ``before`` still exists with the same content."""
    return all(p.is_file() and hashlib.sha256(p.read_bytes()).hexdigest() == h for p, h in before.items())


def tree(root: Path) -> set[Path]:
    """Every file and folder under ``root``."""
    return set(root.rglob("*"))


@pytest.fixture
def project(scene_dir, tmp_path, monkeypatch):
    """``P/images`` (the scene), ``P/truth`` (its ground truth), and the oracle that the CLI matches with."""
    image_dir, truth, oracle = scene_dir
    monkeypatch.setattr(reconstruct_stages, "LazyPMatch", lambda model, root, config: oracle)
    shutil.copytree(image_dir, tmp_path / "P" / "images")
    shutil.copytree(truth, tmp_path / "P" / "truth")
    return tmp_path / "P", oracle


def reconstruct_cli(images: Path, output: Path, *options: str) -> int:
    return main(["reconstruct", str(images), "-o", str(output), "--mapping-budget", "off", *options])


@pytest.mark.parametrize(("where", "refused"), [("images", True), ("images/run", False), (".", False),
                                                ("truth", True), ("truth/run", True)])
def test_reconstruct_outputs_at_inside_and_above_its_inputs(project, capsys, where, refused):
    root, oracle = project
    before, paths = checksums(root / "images", root / "truth"), tree(root)
    code = reconstruct_cli(root / "images", root / where, "--ground-truth", str(root / "truth"))
    if refused:
        assert code == 2 and "outputs never go into an input folder" in one_line_error(capsys)
        assert oracle.calls == 0 and tree(root) == paths  # not even an empty folder was made
    else:
        assert code == 0 and (root / where / "sparse" / "0").is_dir()
        assert reconstruct_cli(root / "images", root / where) == 0  # a rerun reads no output as input
        assert "6/6 images registered" in capsys.readouterr().out
    assert unchanged(before)


@pytest.mark.parametrize("named", ["sparse", "pictures", "pairs.txt"])
def test_reconstruct_refuses_a_folder_whose_outputs_would_replace_an_input(project, capsys, named):
    root, oracle = project
    given = root / named
    if named == "pairs.txt":
        given.write_text("view_00.jpg view_01.jpg\n")
        options, images = ["--pairs", str(given)], root / "images"
    else:
        shutil.move(root / "images", given)
        options, images = [], given
    before = checksums(root)
    assert reconstruct_cli(images, root, *options) == 2
    assert f"would replace {given.resolve()}" in one_line_error(capsys)
    assert oracle.calls == 0 and unchanged(before)


@pytest.fixture
def run(project):
    """A finished run ``P/run`` of ``P/images``."""
    root, _ = project
    assert reconstruct_cli(root / "images", root / "run") == 0
    return root


def export_cli(source: Path, output: Path) -> int:
    return main(["export-mvs", str(source), "-o", str(output), "--pairs-per-image", "0"])


@pytest.mark.parametrize(("where", "refused"), [("images", True), ("images/mvs", True), (".", True),
                                                ("run/sparse/0", True), ("run", True), ("run/sparse", False),
                                                ("mvs", False)])
def test_export_outputs_at_inside_and_above_its_inputs(run, capsys, where, refused):
    root = run
    before, paths = checksums(root / "images", root / "run" / "sparse"), tree(root)
    code = export_cli(root / "run", root / where)
    if refused:
        assert code == 2
        line = one_line_error(capsys)
        assert "outputs never go into an input folder" in line or "would replace" in line
        assert tree(root) == paths
    else:
        assert code == 0 and (root / where / "stereo").is_dir()
    assert unchanged(before)
    assert not (root / "images" / "mvs").exists()


def test_export_refuses_images_changed_since_the_reconstruction(run, capsys):
    root = run
    changed = root / "images" / "view_02.jpg"
    changed.write_bytes(changed.read_bytes()[:-200] + bytes(200))
    assert export_cli(root / "run", root / "mvs") == 1
    line = one_line_error(capsys)
    assert "1 model images" in line and "view_02.jpg" in line and "changed since" in line
    assert not (root / "mvs" / "images").exists()


def test_a_second_run_on_a_locked_folder_stops_and_damages_nothing(project, tmp_path, capsys):
    root, oracle = project
    assert reconstruct_cli(root / "images", root / "run") == 0
    before, calls = checksums(root / "run"), oracle.calls
    with folder_lock(root / "run"):
        assert reconstruct_cli(root / "images", root / "run", "--overwrite") == 1
        line = one_line_error(capsys)
    assert f"another pmatch-sfm run is using {root / 'run'} (pid " in line
    assert oracle.calls == calls
    assert unchanged({p: h for p, h in before.items() if p.name != LOCK_FILE})
    with folder_lock(root / "run"):  # released by the refused run and by the first holder
        pass


def test_a_lock_names_its_holder(tmp_path):
    with folder_lock(tmp_path), pytest.raises(CommandFailure, match=rf"using {tmp_path} \(pid \d+\)"):
        with folder_lock(tmp_path):
            pass


def test_overlap_rules(tmp_path):
    inputs = {"the image folder": tmp_path / "images"}
    (tmp_path / "images").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "images")
    for output in (tmp_path / "images", tmp_path / "link", tmp_path / "images" / "a" / "b"):
        with pytest.raises(ValueError, match="the image folder"):
            check_output_avoids_inputs(output, ("sparse",), inputs)
    check_output_avoids_inputs(tmp_path / "images" / "run", ("sparse",), inputs, may_nest_in=("the image folder",))
    check_output_avoids_inputs(tmp_path, ("sparse",), inputs)  # above: writes tmp_path/sparse only
    with pytest.raises(ValueError, match="would replace"):
        check_output_avoids_inputs(tmp_path, ("imag*",), inputs)
    check_output_avoids_inputs(tmp_path / "out", ("images",), {"the pairs file": None})


def test_a_symbolic_link_among_the_outputs_is_not_written_through(project, capsys):
    root, oracle = project
    (root / "lists").mkdir()
    (root / "lists" / "pairs.txt").write_text("view_00.jpg view_01.jpg\n")
    (root / "run").mkdir()
    (root / "run" / "pairs.txt").symlink_to(root / "lists" / "pairs.txt")
    before = checksums(root / "lists", root / "images")
    assert reconstruct_cli(root / "images", root / "run", "--pairs", str(root / "run" / "pairs.txt")) == 2
    assert "is a symbolic link to" in one_line_error(capsys)
    (root / "run" / "summary.json").symlink_to(root / "images" / "view_00.jpg")  # into the image folder
    (root / "run" / "pairs.txt").unlink()
    assert reconstruct_cli(root / "images", root / "run") == 2
    assert "summary.json is a symbolic link" in one_line_error(capsys)
    assert oracle.calls == 0 and unchanged(before)


def test_a_run_folder_inside_the_image_folder_may_not_hide_images_already_there(project, capsys):
    root, oracle = project
    (root / "images" / "2024").mkdir()
    shutil.copy(root / "images" / "view_00.jpg", root / "images" / "2024" / "extra.jpg")
    assert reconstruct_cli(root / "images", root / "images" / "2024") == 2
    assert "holds 1 images of the image folder" in one_line_error(capsys)
    assert oracle.calls == 0


def test_match_refuses_an_output_that_would_replace_one_of_its_images(tmp_path, capsys):
    import cv2

    from tests.conftest import textured_image
    pair = tmp_path / "pair"
    pair.mkdir()
    for name in ("matches.png", "other.png"):
        cv2.imwrite(str(pair / name), textured_image(64, 64))
    before, paths = checksums(pair), tree(tmp_path)
    assert main(["match", str(pair / "matches.png"), str(pair / "other.png"), "-o", str(pair)]) == 2
    assert "would replace" in one_line_error(capsys)
    assert unchanged(before) and tree(tmp_path) == paths
