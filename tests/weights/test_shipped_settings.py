"""The inference settings of the shipped weights, as the code names them, are those the files hold."""

from __future__ import annotations

import pytest

from pmatch_sfm import weights as shipped
from pmatch_sfm.model.pmatch import PMatch


@pytest.mark.parametrize("name", sorted(shipped.SHIPPED))
def test_each_shipped_checkpoint_holds_the_sizes_its_entry_names(name):
    entry, config = shipped.SHIPPED[name], PMatch.from_pretrained(name).config
    assert (config.working_size, config.upsample_size) == (entry.working_size, entry.upsample_size)
    assert config.fixed_working_size is None and config.fixed_upsample_size is None


def test_the_default_is_shipped():
    assert shipped.DEFAULT in shipped.SHIPPED
