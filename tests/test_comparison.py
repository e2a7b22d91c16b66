"""The comparison over training seeds: pooled cells, paired tests, the claims and the
choice of the rivals that get more seeds."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from gap.reproduction.folder import eval_name
from gap.reproduction.pipeline import _rival_cells
from gap.reproduction.presets import PRESETS
from gap.reproduction.seed_analysis import (
    cell,
    error_claims,
    plot_success,
    success_claims,
    versus,
    versus_all,
)
from gap.stats import mcnemar_exact


def write_eval(out: Path, model: str, seed: int, task: int, successes: list[int]) -> dict:
    """A `gap eval` folder's trials.csv on the shared trial seeds; its summary's numbers."""
    folder = out / "eval" / eval_name(model, seed) / f"task{task}"
    folder.mkdir(parents=True)
    with open(folder / "trials.csv", "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["trial", "seed", "success", "final_distance"])
        for trial, hit in enumerate(successes):
            writer.writerow([trial, 1000 + trial, hit, 0.0 if hit else 1.0])
    return {
        "rate": sum(successes) / len(successes),
        "successes": sum(successes),
        "trials": len(successes),
    }


def test_a_cell_pools_its_seeds_trials_and_averages_their_rates():
    found = cell(
        [{"rate": 0.5, "successes": 10, "trials": 20}, {"rate": 0.7, "successes": 14, "trials": 20}]
    )
    assert found.mean == pytest.approx(0.6) and (found.successes, found.trials) == (24, 40)
    assert found.text().endswith("(seeds 50% / 70%)")
    single = cell([{"rate": 0.25, "successes": 5, "trials": 20}])
    assert "seeds" not in single.text() and single.text().startswith("25% [")


def test_gap_against_a_rival_pairs_seed_k_with_seed_k_only(tmp_path):
    gap = [
        write_eval(tmp_path, "gap", 0, 1, [1] * 8 + [0] * 2),
        write_eval(tmp_path, "gap", 1, 1, [1] * 10),
    ]
    rival = [write_eval(tmp_path, "standard", 0, 1, [0] * 6 + [1] * 4)]
    results = {("gap", 1): gap, ("standard", 1): rival}
    row = versus(tmp_path, results, "standard", 1)
    # seed 0 against seed 0 only: trials 0-5 only GAP solved, 8-9 only the rival
    assert (row.only_gap, row.only_rival, row.pairs) == (6, 2, 10)
    assert row.p_value == pytest.approx(mcnemar_exact(6, 2))
    assert row.margin == pytest.approx(0.9 - 0.4) and row.runs is None
    assert row.verdict == "not significant"  # 6 against 2 is not enough


def test_claims_read_significance_and_direction(tmp_path):
    results = {}
    for task in (1, 2):
        results["gap", task] = [write_eval(tmp_path, "gap", 0, task, [1] * 40 + [0] * 10)]
        rival = [0] * 40 + [1] * 2 + [0] * 8 if task == 1 else [1] * 50
        results["standard", task] = [write_eval(tmp_path, "standard", 0, task, rival)]
    rows = versus_all(tmp_path, results, ["gap", "standard"], [1, 2])
    assert [r.verdict for r in rows] == ["holds", "does not hold"]
    claims = {claim: verdict for claim, verdict, _ in success_claims(rows, [1, 2])}
    assert claims["GAP at or above every comparison on every task"] == "does not hold"
    assert claims["the largest margin on Task 2"] == "does not hold"
    assert (
        plot_success(results, ("gap", "standard"), [1, 2], tmp_path / "fig.png").stat().st_size > 0
    )


def test_error_claims_test_the_paper_s_three_expectations(tmp_path):
    table = tmp_path / "model_error.csv"
    rows = [  # model, group, mean, s.e.
        ("gap", "all", 0.020, 0.001),
        ("gap", "best 10", 0.004, 0.0005),
        ("standard", "all", 0.015, 0.001),
        ("standard", "best 10", 0.012, 0.001),
        ("gap-no-goal", "all", 0.010, 0.001),
        ("gap-no-goal", "best 10", 0.011, 0.002),
    ]
    with open(table, "w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(["model", "group", "step", "mse_mean", "mse_se"])
        writer.writerows([m, g, "all", mean, se] for m, g, mean, se in rows)
    claims = {claim: verdict for claim, verdict, _ in error_claims(table)}
    assert claims == {
        "GAP's error is not the lowest over all sequences": "holds",
        "GAP's error by far the lowest on the best 10": "holds",
        "GAP (-Goal Cond)'s error worse on the best 10 than over all": "not significant",
    }


def test_the_best_rival_and_the_close_ones_get_gap_s_seeds():
    preset = PRESETS["compare"]
    summary = lambda rate: {"rate": rate}  # noqa: E731
    results = {
        ("gap", 1): [summary(0.6)] * 3,
        ("standard", 1): [summary(0.3)] * 3,  # three seeds already
        ("gap-no-goal", 1): [summary(0.55)],  # the best rival
        ("gap-no-residual", 1): [summary(0.4)],  # neither the best nor close
        ("inverse", 1): [summary(0.52)],  # within 10 points
        ("rig", 1): [summary(0.0)],
        ("gap", 3): [summary(0.5)] * 3,
        ("standard", 3): [summary(0.2)] * 3,  # the best rival, with its seeds
        ("rig", 3): [summary(0.1)],
        ("gap", 4): [summary(0.0)] * 3,
        ("standard", 4): [summary(0.6)] * 3,
        ("inverse", 4): [summary(0.08)],  # close, and it plans
        ("rig", 4): [summary(0.01)],  # close, but both fail: no seeds
    }
    cells = _rival_cells(preset, results, [1, 3, 4])
    assert cells == [
        (("blocks", "gap-no-goal", 1), 1),
        (("blocks", "gap-no-goal", 2), 1),
        (("blocks", "inverse", 1), 1),
        (("blocks", "inverse", 2), 1),
        (("door", "inverse", 1), 4),
        (("door", "inverse", 2), 4),
    ]
    assert _rival_cells(preset, results, [3]) == []  # only the tasks asked about
