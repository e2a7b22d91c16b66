"""`gap compare`: planners evaluated on the same trials, side by side, with a paired test.

Two `gap eval` runs with the same task, ``--trials`` and ``--seed`` plan from the same starts
and goals, so the exact McNemar test on the trials only one of them solved says whether their
difference is more than chance. That test sees the trials' noise only; ``--against`` compares
two configurations over several training runs each, with an exact permutation test and a
bootstrap interval over the runs: every run's success rate is one observation (the mean over
its weight snapshots, `gap eval --iteration`, where several are given: one checkpoint's rate
moves by up to 20 points from the next one's).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from gap.errors import GapError
from gap.runs import read_json, read_table
from gap.stats import compare_runs, mcnemar_exact, wilson_interval


@dataclass(frozen=True)
class Evaluation:
    """One `gap eval` output folder: its task and planner, and success per trial seed."""

    folder: Path
    task: int
    planner: str
    successes: dict[int, bool]
    run: Path | None = None  # the training run planned with, where summary.json records it

    @property
    def rate(self) -> float:
        return sum(self.successes.values()) / len(self.successes)


@dataclass(frozen=True)
class PairedComparison:
    """Two evaluations on the same trials: who solved what, and the exact McNemar p."""

    only_first: int
    only_second: int
    p_value: float


def read_successes(table: Path) -> dict[int, bool]:
    """Success per trial seed from a `gap eval` ``trials.csv``."""
    return {int(row["seed"]): row["success"] == "1" for row in read_table(table)}


def load_evaluation(folder: Path) -> Evaluation:
    """Read a `gap eval` output folder; a clear error when it is not one."""
    summary_path, table = folder / "summary.json", folder / "trials.csv"
    if not (summary_path.is_file() and table.is_file()):
        raise GapError(f"{folder} is not a `gap eval` output (needs summary.json and trials.csv)")
    summary = read_json(summary_path)
    successes = read_successes(table)
    if not successes:
        raise GapError(f"{table} has no trials")
    run = summary.get("model", {}).get("run")
    run = None if run is None else Path(run)
    return Evaluation(folder, int(summary["task"]), str(summary["planner"]), successes, run)


def by_run(evaluations: list[Evaluation]) -> dict[Path, list[Evaluation]]:
    """Evaluations grouped by their training run (an evaluation that records none is a run
    of its own), in the order given."""
    groups: dict[Path, list[Evaluation]] = {}
    for evaluation in evaluations:
        key = evaluation.run if evaluation.run is not None else evaluation.folder.resolve()
        groups.setdefault(key, []).append(evaluation)
    return groups


def paired(first: dict[int, bool], second: dict[int, bool]) -> PairedComparison:
    """The paired comparison of two success tables over the same trial seeds."""
    if first.keys() != second.keys():
        raise GapError(
            "the two evaluations ran different trials (their trial seeds differ): "
            "evaluate both with the same --trials and --seed"
        )
    only_first = sum(first[seed] and not second[seed] for seed in first)
    only_second = sum(second[seed] and not first[seed] for seed in first)
    return PairedComparison(only_first, only_second, mcnemar_exact(only_first, only_second))


def comparison_table(evaluations: list[Evaluation]) -> list[str]:
    """Markdown rows: each evaluation's success, and its paired test against the first."""
    tasks = {e.task for e in evaluations}
    if len(tasks) > 1:
        raise GapError(f"the evaluations are of different tasks ({sorted(tasks)}): pick one task")
    reference = evaluations[0]
    lines = [
        f"Task {reference.task}, {len(reference.successes)} trials; paired against "
        f"{reference.folder} (exact McNemar test on the trials only one of the two solved).",
        "",
        "| evaluation | planner | success, 95 % Wilson | only this one | only the first | p |",
        "|---|---|---|---|---|---|",
    ]
    for evaluation in evaluations:
        solved, trials = sum(evaluation.successes.values()), len(evaluation.successes)
        low, high = wilson_interval(solved, trials)
        rate = f"{solved / trials:.0%} [{low:.0%}, {high:.0%}]"
        cells = [str(evaluation.folder), evaluation.planner, rate]
        if evaluation is reference:
            cells += ["-", "-", "-"]
        else:
            result = paired(evaluation.successes, reference.successes)
            cells += [str(result.only_first), str(result.only_second), f"{result.p_value:.2g}"]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def runs_table(first: list[Evaluation], second: list[Evaluation]) -> list[str]:
    """Markdown: two groups of training runs (one evaluation each, or several of one run's
    snapshots, averaged; the same trials), their success per run and mean, and the test of
    the difference over the runs."""
    everything = first + second
    folders = [e.folder.resolve() for e in everything]
    if len(set(folders)) < len(folders):
        raise GapError("an evaluation is given twice: each run counts once")
    if len({e.task for e in everything}) > 1:
        raise GapError("the evaluations are of different tasks: pick one task")
    if any(e.successes.keys() != everything[0].successes.keys() for e in everything):
        raise GapError(
            "the evaluations ran different trials (their trial seeds differ): "
            "evaluate every run with the same --trials and --seed"
        )
    runs = [by_run(first), by_run(second)]
    shared = runs[0].keys() & runs[1].keys()
    if shared:
        raise GapError(f"{sorted(shared)[0]} is evaluated on both sides: each run counts once")
    rates = [[sum(e.rate for e in g) / len(g) for g in side.values()] for side in runs]
    if min(len(r) for r in rates) < 2:
        raise GapError("--against compares two groups of at least two training runs each")
    result = compare_runs(*rates)
    low, high = result.interval
    lines = [
        f"Task {everything[0].task}, {len(everything[0].successes)} trials per run; "
        f"{len(rates[0])} training runs against {len(rates[1])}, each run's success rate "
        "(the mean over its snapshots where several are given) one observation.",
        "",
        "| configuration | runs | success per run | mean |",
        "|---|---|---|---|",
    ]
    for name, side, mean in (
        ("first", runs[0], result.mean_first),
        ("--against", runs[1], result.mean_second),
    ):
        per_run = ", ".join(_run_cell(group) for group in side.values())
        lines.append(f"| {name} | {len(side)} | {per_run} | {mean:.1%} |")
    lines += [
        "",
        f"Difference of the means {100 * result.difference:+.1f} points, 95 % bootstrap "
        f"interval over the runs [{100 * low:+.1f}, {100 * high:+.1f}]; exact permutation "
        f"test over the runs p = {result.p_value:.2g} (the smallest p that "
        f"{len(rates[0])} runs against {len(rates[1])} can give: {result.smallest_p:.2g}).",
    ]
    return lines


def _run_cell(group: list[Evaluation]) -> str:
    """One run's success: its rate, or the mean and range of its snapshots' rates."""
    rates = [e.rate for e in group]
    if len(rates) == 1:
        return f"{rates[0]:.0%}"
    return (
        f"{sum(rates) / len(rates):.0%} ({len(rates)} snapshots, {min(rates):.0%}-{max(rates):.0%})"
    )
