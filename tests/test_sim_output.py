"""Output directories and files that are whole or absent (sim.output)."""

from __future__ import annotations

import pytest

from maps.errors import BadInputError
from sim.output import staged_output_dir


def test_a_run_lands_whole_and_a_failed_one_leaves_the_directory_as_it_was(tmp_path):
    out = tmp_path / "run"
    with staged_output_dir(out) as stage:
        (stage / "metrics.json").write_text("{}")
    assert (out / "metrics.json").read_text() == "{}"
    with pytest.raises(RuntimeError), staged_output_dir(out) as stage:
        (stage / "metrics.json").write_text('{"new": 1}')
        raise RuntimeError("the run failed")
    assert (out / "metrics.json").read_text() == "{}"
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # no staging directory left


def test_an_earlier_runs_optional_output_goes_and_the_users_files_stay(tmp_path):
    out = tmp_path / "run"
    with staged_output_dir(out, optional=("bag",)) as stage:
        (stage / "metrics.json").write_text("1")
        (stage / "bag").mkdir()
        (stage / "bag" / "x.mcap").write_text("bag")
    (out / "notes.txt").write_text("mine")
    with staged_output_dir(out, optional=("bag",)) as stage:  # the next run writes no bag
        (stage / "metrics.json").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == ["metrics.json", "notes.txt"]
    assert (out / "metrics.json").read_text() == "2"


def test_an_empty_output_path_is_refused(tmp_path):
    with pytest.raises(BadInputError, match="empty"), staged_output_dir(""):
        pass
