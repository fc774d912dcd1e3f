"""Methods by name: the name grammar, checked before anything is built, and what each name sets."""

import pytest

from pmatch_sfm.benchmarks.method_names import check_method_name, parse_pmatch_name
from pmatch_sfm.benchmarks.methods import build_methods
from pmatch_sfm.matching.propagation import PropagationConfig
from pmatch_sfm.matching.selection import SelectionConfig
from pmatch_sfm.matching.subpixel import SubpixelConfig


def test_pmatch_method_names_set_the_subpixel_refinement():
    names = ["pmatch", "pmatch-subpixel:off", "pmatch-subpixel:5:0.7:0.8"]
    methods = build_methods(names)
    assert [m.name for m in methods.values()] == names
    assert [m.subpixel for m in methods.values()] == [SubpixelConfig(), None, SubpixelConfig(discard_below=0.8)]
    with pytest.raises(ValueError, match="pmatch-subpixel:wide"):
        build_methods(["pmatch-subpixel:wide"])


def test_pmatch_method_names_set_the_propagation():
    names = ["pmatch-propagation:off", "pmatch-propagation:4,8:0.1:0.8-subpixel:off"]
    methods = list(build_methods(names).values())
    assert [m.name for m in methods] == names
    assert [(m.propagation, m.subpixel) for m in methods] == [
        (None, SubpixelConfig()), (PropagationConfig(distances=(4, 8), margin=0.1), None)]
    assert methods[1].matching_config().propagation == PropagationConfig(distances=(4, 8), margin=0.1)
    with pytest.raises(ValueError, match="pmatch-propagation:near"):
        build_methods(["pmatch-propagation:near"])


def test_pmatch_method_names_set_the_selection():
    names = ["pmatch-selection:off", "pmatch-subpixel:off-selection:3:8", "pmatch"]
    methods = list(build_methods(names).values())
    assert [m.name for m in methods] == names
    assert [m.matching_config().selection for m in methods] == [None, SelectionConfig(oversample=3.0, bins=8),
                                                                SelectionConfig()]
    with pytest.raises(ValueError, match="sets a step twice"):
        build_methods(["pmatch-selection:off-selection:2"])


def test_names_are_checked_without_building_anything():
    assert parse_pmatch_name("pmatch:runs/a/best.pth-subpixel:off").weights == "runs/a/best.pth"
    assert parse_pmatch_name("pmatch").weights is None and parse_pmatch_name("sift") is None
    for name in ("pmatch", "pmatch:w.pth", "sift", "disk-lightglue"):
        assert check_method_name(name) == name
    with pytest.raises(ValueError, match="unknown method 'superpoint'.*sift"):
        check_method_name("superpoint")
    with pytest.raises(ValueError, match="unknown method 'loftr'"):
        build_methods(["sift", "loftr"])  # before SIFT is built
