"""Whole-or-nothing writes (atmo_deploy/files.py): the recipe and sweep states, the bundle's
seed spread and the training checkpoint."""

import json

import pytest

from atmo_deploy.files import replace_atomically, write_json_atomically


def test_a_write_that_fails_halfway_leaves_the_old_file_and_no_partial(tmp_path):
    path = tmp_path / "state.json"
    write_json_atomically(path, {"done": ["segment-1"]})

    def half_then_fail(partial):
        partial.write_text('{"done": [')
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        replace_atomically(path, half_then_fail)
    assert json.loads(path.read_text()) == {"done": ["segment-1"]}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]
    write_json_atomically(path, {"done": ["segment-1", "segment-2"]})
    assert json.loads(path.read_text())["done"] == ["segment-1", "segment-2"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.json"]
