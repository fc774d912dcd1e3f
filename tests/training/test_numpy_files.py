"""Object arrays load without unpickling code; everything else is refused before it runs."""

import io
import os
import pickle

import numpy as np
import pytest
from numpy.lib import format as npy_format

from pmatch_sfm.training.datasets.numpy_files import UnsafePickleError, load_npy, load_npz


def scene_like_arrays():
    pair_infos = np.empty(2, dtype=object)
    pair_infos[0] = ((0, 1), np.float64(0.4), np.array([[1, 2]]))
    pair_infos[1] = ((1, 2), 0.6, None)
    paths = np.array(["a.jpg", None, "c.jpg"], dtype=object)
    return {"image_paths": paths, "poses": np.stack([np.eye(4)] * 3), "pair_infos": pair_infos}


def assert_same(loaded, arrays):
    assert set(loaded) == set(arrays)
    assert list(loaded["image_paths"]) == ["a.jpg", None, "c.jpg"]
    np.testing.assert_array_equal(loaded["poses"], arrays["poses"])
    (pair, overlap, matches), second = loaded["pair_infos"]
    assert pair == (0, 1) and overlap == 0.4 and second == ((1, 2), 0.6, None)
    np.testing.assert_array_equal(matches, [[1, 2]])


def numpy1_npy(array):
    """``.npy`` bytes as numpy 1 wrote them: object arrays pickled with protocol 3 and ``numpy.core`` names."""
    stream = io.BytesIO()
    if not array.dtype.hasobject:
        np.save(stream, array)
        return stream.getvalue()
    npy_format.write_array_header_1_0(stream, npy_format.header_data_from_array_1_0(array))
    pickled = pickle.dumps(array, protocol=3).replace(b"numpy._core.multiarray\n", b"numpy.core.multiarray\n")
    assert b"cnumpy.core.multiarray\n_reconstruct" in pickled
    return stream.getvalue() + pickled


def test_object_arrays_of_numpy_1_and_2_load(tmp_path):
    arrays = scene_like_arrays()
    np.savez(tmp_path / "numpy2.npz", **arrays)
    assert_same(load_npz(tmp_path / "numpy2.npz"), arrays)
    for name, array in arrays.items():
        (tmp_path / f"{name}.npy").write_bytes(numpy1_npy(array))
    assert_same({name: load_npy(tmp_path / f"{name}.npy") for name in arrays}, arrays)
    np.save(tmp_path / "dict.npy", {"pairs": [(0, 1)], "overlaps": np.array([0.5])})
    assert load_npy(tmp_path / "dict.npy").item()["pairs"] == [(0, 1)]


class System:
    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return os.system, (self.command,)


def test_a_pickle_naming_other_code_is_refused_and_never_called(tmp_path):
    marker = tmp_path / "ran"
    payload = np.empty(1, dtype=object)
    payload[0] = ["fine", System(f"touch {marker}")]
    np.savez(tmp_path / "evil.npz", image_paths=np.array(["a.jpg"]), pair_infos=payload)
    with pytest.raises(UnsafePickleError, match=r"evil\.npz:pair_infos\.npy refers to (posix|os)\.system"):
        load_npz(tmp_path / "evil.npz")
    assert not marker.exists()


@pytest.mark.parametrize("damage", [lambda data: data[:len(data) // 2], lambda data: b"not an array"])
def test_damaged_files_are_a_value_error_naming_them(tmp_path, damage):
    np.save(tmp_path / "scene.npy", scene_like_arrays()["pair_infos"])
    (tmp_path / "scene.npy").write_bytes(damage((tmp_path / "scene.npy").read_bytes()))
    with pytest.raises(ValueError, match="scene.npy is not a readable .npy array"):
        load_npy(tmp_path / "scene.npy")
    (tmp_path / "scene.npz").write_bytes(b"PK not a zip")
    with pytest.raises(ValueError, match="scene.npz is not an .npz archive"):
        load_npz(tmp_path / "scene.npz")
