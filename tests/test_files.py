"""jaxnav.files.atomic_write: the target is the old file or the new one, never a part."""

import csv
import json
import os

import pytest

from jaxnav.files import atomic_write


def test_atomic_write_replaces_the_file_when_the_block_ends(tmp_path):
    path = tmp_path / "a.json"
    path.write_text('{"old": 1}')
    with atomic_write(path) as f:
        json.dump({"new": 2}, f)
        assert json.loads(path.read_text()) == {"old": 1}      # not yet replaced mid-write
    assert json.loads(path.read_text()) == {"new": 2}
    assert os.listdir(tmp_path) == ["a.json"]


def test_atomic_write_keeps_the_old_file_when_the_write_fails(tmp_path):
    path = tmp_path / "metrics.csv"
    path.write_text("update\n1\n")
    with pytest.raises(RuntimeError, match="killed"):
        with atomic_write(path, newline="") as f:
            f.write("update\n1\n2\n")
            raise RuntimeError("killed")
    assert path.read_text() == "update\n1\n"
    assert os.listdir(tmp_path) == ["metrics.csv"]              # the temporary file is removed


def test_atomic_write_creates_a_new_file_and_passes_newline_to_csv(tmp_path):
    path = tmp_path / "m.csv"
    with atomic_write(str(path), newline="") as f:
        w = csv.writer(f)
        w.writerow(["a", "b"])
        w.writerow([1, 2])
    assert path.read_bytes() == b"a,b\r\n1,2\r\n"               # csv's own line ends, not doubled


def test_run_files_are_written_through_atomic_write(tmp_path, monkeypatch):
    """eval.json and metrics.csv (beside config.yaml, tested in test_config) keep their old
    contents when a write fails part-way."""
    from jaxnav.evaluate import table as T
    from jaxnav.learn import rundir as R

    R.write_metrics(str(tmp_path / "metrics.csv"), [{"update": 1}])
    before = (tmp_path / "metrics.csv").read_text()

    class Broken(csv.DictWriter):
        def writerow(self, row):
            raise OSError("disk full")

    monkeypatch.setattr(R.csv, "DictWriter", Broken)
    with pytest.raises(OSError, match="disk full"):
        R.write_metrics(str(tmp_path / "metrics.csv"), [{"update": 1}, {"update": 2}])
    monkeypatch.undo()
    assert (tmp_path / "metrics.csv").read_text() == before

    table = T.EvalTable(rows=[{"method": "always_go", "layout": "four_way", "p_aggressive": 0.5, "pedestrians": True,
                               "manipulate": "none", "episodes": 4}], seconds=1.0)
    T.write_eval_json(table, str(tmp_path))
    before = (tmp_path / "eval.json").read_text()

    def broken_dump(data, f, **kw):
        f.write("{")
        raise OSError("disk full")

    monkeypatch.setattr(T.json, "dump", broken_dump)
    with pytest.raises(OSError, match="disk full"):
        T.write_eval_json(table, str(tmp_path))
    monkeypatch.undo()
    assert (tmp_path / "eval.json").read_text() == before
    assert sorted(os.listdir(tmp_path)) == ["eval.json", "metrics.csv"]
