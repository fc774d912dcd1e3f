"""The options layer: every default lives in a config, files and options build the same configs."""

from __future__ import annotations

import argparse
import json

import pytest

from pmatch_sfm.cli import build_parser, main
from pmatch_sfm.cli.options import command_config
from pmatch_sfm.matching.propagation import PropagationConfig
from pmatch_sfm.model.spec import ModelSpec
from pmatch_sfm.sfm.reconstruct import ReconstructConfig

HELP_AND_VERSION = (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)


def _parsers(parser: argparse.ArgumentParser, name: str = "pmatch-sfm"):
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


def test_no_option_has_a_default_of_its_own():
    defaults = [f"{name} {action.option_strings[0]} = {action.default!r}"
                for name, parser in _parsers(build_parser()) for action in parser._actions
                if action.option_strings and not isinstance(action, HELP_AND_VERSION)
                and action.default not in (None, argparse.SUPPRESS)]
    assert not defaults, "options with a default outside the configs:\n" + "\n".join(defaults)


def test_every_command_of_the_library_takes_a_config_file():
    for name, parser in _parsers(build_parser()):
        flags = {flag for action in parser._actions for flag in action.option_strings}
        if name.split()[-1] in ("reconstruct", "localize", "export-mvs", "match", "finetune", "pretrain",
                                "benchmark"):
            assert {"--config", "--print-config"} <= flags, name


def test_options_name_their_field_and_quote_the_configs_default(capsys):
    with pytest.raises(SystemExit):
        main(["reconstruct", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "--num-matches NUM_MATCHES" in text and "(default: 5000)" in text
    assert "--propagation" in text and f"(default: {PropagationConfig().spelling()})" in text
    assert "--screen-pairs, --no-screen-pairs" in text


def _parse(*options):
    return command_config(build_parser().parse_args(["reconstruct", "images", "-o", "out", *options]))


def test_off_switches_an_optional_setting_off_and_not_giving_it_keeps_the_default():
    assert _parse() == ReconstructConfig()
    config = _parse("--max-cycle-error", "off", "--max-image-pixels", "off", "--mapping-budget", "off")
    assert config.matching.max_cycle_error is None and config.max_image_pixels is None
    assert config.mapping.budget is None
    assert _parse("--weights", "w.pth", "--device", "cpu").model == ModelSpec(weights="w.pth", device="cpu")


@pytest.mark.parametrize("suffix", [".json", ".toml"])
def test_a_config_file_gives_the_config_and_options_override_it(tmp_path, capsys, suffix):
    given = _parse("--num-matches", "1234", "--propagation", "off", "--camera-mode", "single")
    assert main(["reconstruct", "images", "-o", "out", "--num-matches", "1234", "--propagation", "off",
                 "--camera-mode", "single", "--print-config"]) == 0
    printed = json.loads(capsys.readouterr().out)
    path = tmp_path / f"config{suffix}"
    if suffix == ".json":
        path.write_text(json.dumps(printed))
    else:  # TOML has no null: the spelling "off" switches a setting off
        path.write_text('[matching]\nnum_matches = 1234\npropagation = "off"\n[camera]\nmode = "single"\n')
    assert _parse("--config", str(path)) == given
    assert _parse("--config", str(path), "--num-matches", "99").matching.num_matches == 99


def test_a_config_file_with_an_unknown_key_is_a_usage_error(tmp_path, capsys):
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"matching": {"num_matchez": 3}}))
    assert main(["reconstruct", "images", "-o", str(tmp_path / "out"), "--config", str(path)]) == 2
    assert "num_matchez" in capsys.readouterr().err and not (tmp_path / "out").exists()


def test_command_modules_stay_short():
    from pathlib import Path

    import pmatch_sfm.cli
    folder = Path(pmatch_sfm.cli.__file__).parent
    long = {p.name: n for p in folder.glob("*.py") if p.name != "options.py"
            for n in [len(p.read_text().splitlines())] if n > 80}
    assert not long, f"command modules over 80 lines (move logic into the library): {long}"


def test_a_switch_keeps_the_section_a_config_file_set(tmp_path):
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"pairing": {"screening": {"min_inliers": 80}}}))
    assert _parse("--config", str(path), "--screen-pairs").pairing.screening.min_inliers == 80
    assert _parse("--config", str(path), "--no-screen-pairs").pairing.screening is None
    assert _parse("--screen-min-inliers", "70").pairing.screening.min_inliers == 70  # implies the switch


def test_a_switch_turned_off_with_an_option_of_its_section_is_a_usage_error(tmp_path, capsys):
    assert main(["reconstruct", "images", "-o", str(tmp_path / "out"), "--no-screen-pairs",
                 "--screen-working-size", "128"]) == 2
    assert "--no-screen-pairs switches off what --screen-working-size sets" in capsys.readouterr().err


def test_whole_numbers_in_a_file_are_the_same_setting_as_floats(tmp_path):
    path = tmp_path / "config.toml"
    path.write_text("[matching]\nmax_cycle_error = 2\n")
    config = _parse("--config", str(path))
    assert config == ReconstructConfig() and isinstance(config.matching.max_cycle_error, float)


@pytest.mark.parametrize("text, said", [('[matching]\nnum_matches = "many"\n', "expected a whole number"),
                                        ("matching = 3\n", "expected a table of settings"),
                                        ("[merge]\ncell_size = true\n", "expected a number")])
def test_a_value_of_the_wrong_type_in_a_file_is_a_usage_error(tmp_path, capsys, text, said):
    path = tmp_path / "config.toml"
    path.write_text(text)
    assert main(["reconstruct", "images", "-o", str(tmp_path / "out"), "--config", str(path)]) == 2
    assert said in capsys.readouterr().err


def test_off_is_a_value_only_where_the_default_is_one(capsys):
    with pytest.raises(SystemExit):
        _parse("--official-settings", "off")
    assert "invalid choice: 'off'" in capsys.readouterr().err
    assert _parse("--weights", "off").model.weights == "off"  # a file may be called that
    assert _parse("--propagation", "off").matching.propagation is None


def test_print_config_checks_the_camera():
    with pytest.raises(ValueError, match="unknown camera model 'FOO'"):
        _parse("--camera-model", "FOO")
