"""Output paths are checked before any work: one clear message per kind of bad path."""

import pytest

from pmatch_sfm.storage import check_output_file, check_output_folder


def test_a_dangling_symbolic_link_is_named_for_output_files_and_folders(tmp_path):
    (tmp_path / "link").symlink_to(tmp_path / "gone")
    with pytest.raises(ValueError, match=r"-o .*link is a dangling symbolic link \(to .*gone, which does not exist\); "
                                         "remove it or choose another file"):
        check_output_file(tmp_path / "link")
    with pytest.raises(ValueError, match=r"--register .*link/new: .*link is a dangling symbolic link .*; remove it or "
                                         "choose another folder"):
        check_output_folder(tmp_path / "link" / "new", "--register")
    assert not (tmp_path / "gone").exists()


def test_a_file_given_as_folder_is_called_a_file(tmp_path):
    (tmp_path / "run").write_text("")
    with pytest.raises(ValueError, match="--run-dir .*run is a file, not a folder; name a new or an existing folder"):
        check_output_folder(tmp_path / "run", "--run-dir")
    assert check_output_folder(tmp_path / "new" / "run") == tmp_path / "new" / "run"
    assert (tmp_path / "new" / "run").is_dir()
