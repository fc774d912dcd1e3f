import json
import math

import numpy as np
import pytest

from pmatch_sfm.strict_json import json_text, write_json


def strict_loads(text):
    def refuse(constant):
        raise ValueError(f"{constant} is not JSON")
    return json.loads(text, parse_constant=refuse)


def test_non_finite_floats_become_null_at_any_depth(tmp_path):
    data = {"median": math.nan, "errors": [1.5, math.inf, (-math.inf, np.float64("nan"))], "name": "a", "n": 3}
    expected = {"median": None, "errors": [1.5, None, [None, None]], "name": "a", "n": 3}
    assert strict_loads(json_text(data)) == expected
    assert strict_loads(write_json(tmp_path / "out.json", data).read_text()) == expected
    assert json_text({"x": 1}, indent=2) == '{\n  "x": 1\n}'


def test_what_default_returns_is_made_finite_too():
    assert strict_loads(json_text({"value": np.float32("nan"), "ok": np.float32(2)}, default=float)) == {
        "value": None, "ok": 2.0}
    with pytest.raises(TypeError):
        json_text({"value": np.float32(1)})
