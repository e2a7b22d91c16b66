"""`gap reproduce --tables`: a reproduction carried to a new folder by its small outputs."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import pytest

from gap.errors import GapError
from gap.reproduction.pipeline import reproduce
from gap.reproduction.presets import PRESETS

PRESET = replace(PRESETS["smoke"], tasks=(1,), diagnose_tasks=(1,))


def _results(report) -> str:
    """The report without its stage times, which differ from run to run."""
    return report.read_text().split("## Time per stage")[0]


@pytest.fixture(scope="module")
def first_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("carried")
    tables = root / "tables"
    return root, tables, reproduce(PRESET, root / "first", device="cpu", tables=tables)


def test_the_tables_keep_the_small_outputs_and_no_data_or_model(first_run):
    root, tables, _ = first_run
    for kept in ("eval/gap/task1/trials.csv", "runs/blocks-gap/config.json", "report.md"):
        assert (tables / kept).is_file()
    assert (tables / "diagnose" / "task1" / "summary.json").is_file()
    assert not (tables / "data").exists()
    assert not [*tables.rglob("checkpoint.pt"), *tables.rglob("*.gif"), *tables.rglob(".*")]
    assert (root / "first" / "eval" / "gap" / "task1" / "episodes.gif").is_file()


def test_a_new_folder_goes_on_from_the_tables_training_nothing_no_stage_needs(first_run):
    root, tables, report = first_run
    second = root / "second"
    (tables / "README.md").write_text("what this tables folder is, for its readers")
    again = reproduce(PRESET, second, device="cpu", tables=tables)
    assert not (second / "README.md").exists()  # the folder's own page, not an output
    assert _results(again) == _results(report)
    assert not (second / "data").exists()
    assert not list(second.rglob("checkpoint.pt"))


def test_a_stage_still_to_run_trains_only_its_models_and_leaves_the_rest_standing(
    first_run, capsys
):
    root, tables, report = first_run
    partial = root / "partial"
    shutil.copytree(tables, partial)
    shutil.rmtree(partial / "diagnose")  # the diagnosis is the stage still to run
    third = root / "third"
    reproduce(PRESET, third, device="cpu", tables=partial)
    printed = capsys.readouterr().out
    assert f"{third / 'eval' / 'gap' / 'task1'} exists" in printed  # not planned again
    assert (third / "runs" / "blocks-gap" / "checkpoint.pt").is_file()  # trained for it
    assert (partial / "diagnose" / "task1" / "summary.json").is_file()  # and kept
    evaluation = third / "eval" / "gap" / "task1" / "summary.json"
    written = evaluation.stat().st_mtime_ns
    final = reproduce(PRESET, third, device="cpu", tables=partial)
    assert evaluation.stat().st_mtime_ns == written  # the training again is not "further"
    assert _results(final) == _results(report)


def test_the_tables_of_another_preset_are_refused(tmp_path):
    tables = tmp_path / "tables"
    tables.mkdir()
    (tables / "preset.json").write_text(json.dumps({"name": "quick"}))
    with pytest.raises(GapError, match="tables of another preset"):
        reproduce(PRESET, tmp_path / "out", device="cpu", tables=tables)
