"""smoothturn.fileio: atomic writes (old file or new file, never half of one) and JSON numbers."""
import json
import math

import pytest

from smoothturn.fileio import atomic_path, json_number, write_text_atomic


def test_atomic_write_replaces_the_file_on_success(tmp_path):
    path = tmp_path / "cell.json"
    path.write_text("old")
    write_text_atomic(path, "new ✓")
    assert path.read_text(encoding="utf-8") == "new ✓"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cell.json"]  # no temporary left beside it


@pytest.mark.parametrize("existed", [True, False])
def test_a_failed_atomic_write_leaves_the_old_file_and_no_partial_one(tmp_path, existed):
    path = tmp_path / "cell.json"
    if existed:
        path.write_text("old")
    with pytest.raises(RuntimeError, match="disk full"), atomic_path(path) as tmp:
        assert tmp.parent == path.parent and tmp != path  # same folder: os.replace is atomic there
        tmp.write_text('{"half": ')
        raise RuntimeError("disk full")
    assert (path.read_text() == "old") if existed else not path.exists()
    assert [p.name for p in tmp_path.iterdir()] == (["cell.json"] if existed else [])


def test_json_number_rounds_and_writes_infinity_as_a_string():
    assert json_number(0.1 + 0.2) == 0.3 and json_number(1.23456789012) == 1.23456789
    assert json_number(2) == 2.0 and isinstance(json_number(2), float)
    assert json_number(math.inf) == "inf" and json_number(-math.inf) == "-inf"
    # what a file gets and what a reader makes of it: infinity comes back as infinity
    text = json.dumps([json_number(v) for v in (math.inf, -math.inf, 0.5)], allow_nan=False)
    assert [float(v) for v in json.loads(text)] == [math.inf, -math.inf, 0.5]


def test_json_number_keeps_nan_so_a_strict_writer_refuses_it():
    v = json_number(math.nan)
    assert isinstance(v, float) and math.isnan(v)
    with pytest.raises(ValueError):
        json.dumps(v, allow_nan=False)
