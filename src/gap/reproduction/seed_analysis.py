"""The paper's comparison over training seeds: each system's success on each task, GAP
against every rival, the paper's claims as verdicts, and the bar charts of Figs. 6 and 7.

Every seed of a system plans the same trials (`gap eval --seed 0`), so GAP's seed k and a
rival's seed k form pairs trial by trial; the exact McNemar test pools those pairs over the
seeds both have. Where both have two or more seeds, the seeds are also the observations of
`gap compare --against`'s permutation test (three against three cannot go below p = 0.1).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure  # draws without a backend, so none is set here

from gap.experiments.compare import paired, read_successes
from gap.reproduction.folder import ReproductionFolder
from gap.runs import read_table
from gap.stats import RunsComparison, compare_runs, mcnemar_exact, wilson_interval
from gap.viz.files import save_figure

SIGNIFICANCE = 0.05
LABELS = {
    "gap": "GAP",
    "gap-no-goal": "GAP (-Goal Cond)",
    "gap-no-residual": "GAP (-Residual)",
    "standard": "Standard",
    "inverse": "Inverse model",
    "rig": "RIG",
    "oracle": "Oracle",
}
TITLES = {"fig6": "GAP and the comparisons (Fig. 6)", "fig7": "GAP and its ablations (Fig. 7)"}
FIGURES = {  # the paper's two bar charts: the comparisons, then the ablations
    "fig6": ("gap", "standard", "inverse", "rig"),
    "fig7": ("gap", "gap-no-goal", "gap-no-residual"),
}


@dataclass(frozen=True)
class Cell:
    """One system on one task: its rate per training seed and its trials pooled."""

    rates: tuple[float, ...]
    successes: int
    trials: int

    @property
    def mean(self) -> float:
        return float(np.mean(self.rates))

    @property
    def interval(self) -> tuple[float, float]:
        """The 95 % Wilson interval of the pooled trials."""
        return wilson_interval(self.successes, self.trials)

    def text(self) -> str:
        low, high = self.interval
        if len(self.rates) == 1:
            return f"{self.mean:.0%} [{low:.0%}, {high:.0%}]"
        seeds = " / ".join(f"{rate:.0%}" for rate in self.rates)
        return f"{self.mean:.0%} [{low:.0%}, {high:.0%}] (seeds {seeds})"


def cell(summaries: list[dict]) -> Cell:
    """The cell of one (system, task) from its evaluations' summaries, one a seed."""
    return Cell(
        rates=tuple(float(s["rate"]) for s in summaries),
        successes=sum(int(s["successes"]) for s in summaries),
        trials=sum(int(s["trials"]) for s in summaries),
    )


@dataclass(frozen=True)
class Versus:
    """GAP against one rival on one task."""

    rival: str
    task: int
    margin: float  # GAP's mean rate minus the rival's
    only_gap: int  # pooled over the seeds both have: trials only GAP solved
    only_rival: int
    pairs: int
    p_value: float  # exact McNemar on the pooled pairs
    runs: RunsComparison | None  # the seeds as observations, where both have two or more

    @property
    def verdict(self) -> str:
        """'holds' (GAP at or above, significantly above), 'does not hold' (significantly
        below) or 'not significant'."""
        if self.p_value >= SIGNIFICANCE or self.margin == 0:
            return "not significant"
        return "holds" if self.margin > 0 else "does not hold"

    def test(self) -> str:
        text = (
            f"{self.pairs} paired trials: {self.only_gap} only GAP solved, {self.only_rival}"
            f" only {LABELS.get(self.rival, self.rival)}; McNemar p = {self.p_value:.2g}"
        )
        if self.runs is not None:
            text += f"; over seeds p = {self.runs.p_value:.2g} (lowest possible"
            text += f" {self.runs.smallest_p:.2g})"
        return text


def versus(out: Path, results: dict, rival: str, task: int) -> Versus | None:
    """GAP against ``rival`` on ``task``; None where a trial table is missing."""
    gap, other = results["gap", task], results[rival, task]
    common = min(len(gap), len(other))
    folder = ReproductionFolder(out)
    pairs = zip(folder.trials("gap", task, common), folder.trials(rival, task, common), strict=True)
    tables = list(pairs)
    if not all(a.is_file() and b.is_file() for a, b in tables):
        return None
    successes = [(read_successes(a), read_successes(b)) for a, b in tables]
    comparisons = [paired(a, b) for a, b in successes]
    only_gap = sum(c.only_first for c in comparisons)
    only_rival = sum(c.only_second for c in comparisons)
    runs = None
    if len(gap) >= 2 and len(other) >= 2:
        runs = compare_runs([s["rate"] for s in gap], [s["rate"] for s in other])
    return Versus(
        rival=rival,
        task=task,
        margin=cell(gap).mean - cell(other).mean,
        only_gap=only_gap,
        only_rival=only_rival,
        pairs=sum(len(a) for a, _ in successes),
        p_value=mcnemar_exact(only_gap, only_rival),
        runs=runs,
    )


def versus_all(out: Path, results: dict, models: list[str], tasks: list[int]) -> list[Versus]:
    """GAP against every other system on every task where both were evaluated."""
    rows = (
        versus(out, results, rival, task)
        for task in tasks
        for rival in models
        if rival != "gap" and ("gap", task) in results and (rival, task) in results
    )
    return [row for row in rows if row is not None]


def success_claims(rows: list[Versus], tasks: list[int]) -> list[tuple[str, str, str]]:
    """The paper's Experiment 2 claims as (claim, verdict, evidence)."""
    by_task = {t: [r for r in rows if r.task == t] for t in tasks}
    best_rival = {t: min(found, key=lambda r: r.margin) for t, found in by_task.items() if found}
    if not best_rival:
        return []
    verdicts = [r.verdict for r in rows]
    if "does not hold" in verdicts:
        losses = [
            f"Task {r.task} vs {LABELS.get(r.rival, r.rival)}"
            for r in rows
            if r.verdict == "does not hold"
        ]
        verdict, evidence = "does not hold", "significantly below on " + ", ".join(losses)
    elif all(v == "holds" for v in verdicts):
        verdict, evidence = "holds", "significantly above every rival on every task"
    else:
        unsure = sum(v == "not significant" for v in verdicts)
        verdict = "not significant"
        evidence = f"never significantly below; {unsure} of {len(rows)} comparisons not significant"
    claims = [("GAP at or above every comparison on every task", verdict, evidence)]
    wide = [t for t, r in best_rival.items() if r.margin >= 0.10 and r.verdict == "holds"]
    near = [t for t, r in best_rival.items() if r.margin >= 0.10]
    verdict = (
        "holds" if len(wide) >= 3 else ("does not hold" if len(near) < 3 else "not significant")
    )
    margins = ", ".join(f"Task {t} {r.margin * 100:+.0f}" for t, r in best_rival.items())
    evidence = f"margins over the best rival (points): {margins}; significant and >= 10 on"
    evidence += f" {len(wide)} tasks"
    claims.append(("GAP +10-20 points over the best comparison on 3 of 4 tasks", verdict, evidence))
    if 2 in best_rival and len(best_rival) > 1:
        largest = max(best_rival, key=lambda t: best_rival[t].margin)
        verdict = "holds" if largest == 2 else "does not hold"
        evidence = f"the largest margin is on Task {largest} (point estimates, no test)"
        claims.append(("the largest margin on Task 2", verdict, evidence))
    door = [r for r in rows if r.rival == "gap-no-goal" and r.task in (3, 4)]
    if door:
        far_below = any(r.verdict == "holds" and r.margin > 0.10 for r in door)
        evidence = ", ".join(
            f"Task {r.task}: GAP {r.margin * 100:+.0f} points, p = {r.p_value:.2g}" for r in door
        )
        evidence += " (competitive: not significantly more than 10 points below GAP)"
        verdict = "does not hold" if far_below else "holds"
        claims.append(("GAP (-Goal Cond) competitive on the door tasks", verdict, evidence))
    return claims


def error_claims(table: Path) -> list[tuple[str, str, str]]:
    """The paper's Experiment 1 claims from ``model_error.csv`` (overall mean ± s.e. per
    model and group), each difference tested with a two-sided z-test of two means."""
    if not table.is_file():
        return []
    rows = [r for r in read_table(table) if r["step"] == "all"]
    error = {(r["model"], r["group"]): (float(r["mse_mean"]), float(r["mse_se"])) for r in rows}
    models = list(dict.fromkeys(r["model"] for r in rows))
    groups = list(dict.fromkeys(r["group"] for r in rows))
    gap = next((m for m in models if m.split(" ")[0] == "gap"), None)
    if gap is None or len(models) < 2 or "all" not in groups:
        return []
    best = groups[-1]  # the smallest group: the best 10 sequences by true cost

    def z(a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - b[0]) / max(math.hypot(a[1], b[1]), 1e-12)

    lowest_all = min(models, key=lambda m: error[m, "all"][0])
    verdict = "holds" if lowest_all != gap else "does not hold"
    evidence = f"lowest over all: {lowest_all}"
    claims = [("GAP's error is not the lowest over all sequences", verdict, evidence)]
    others = [m for m in models if m != gap]
    runner_up = min(others, key=lambda m: error[m, best][0])
    score = z(error[runner_up, best], error[gap, best])
    lowest = all(error[gap, best][0] < error[m, best][0] for m in others)
    verdict = (
        "holds" if lowest and score > 1.96 else ("not significant" if lowest else "does not hold")
    )
    evidence = f"GAP {error[gap, best][0]:.4f} vs the next, {runner_up},"
    evidence += f" {error[runner_up, best][0]:.4f} (z = {score:.1f})"
    claims.append((f"GAP's error by far the lowest on the {best}", verdict, evidence))
    no_goal = next((m for m in models if m.split(" ")[0] == "gap-no-goal"), None)
    if no_goal is not None:
        score = z(error[no_goal, best], error[no_goal, "all"])
        verdict = (
            "holds" if score > 1.96 else ("does not hold" if score < -1.96 else "not significant")
        )
        evidence = f"{error[no_goal, best][0]:.4f} on the {best} vs {error[no_goal, 'all'][0]:.4f}"
        evidence += f" over all (z = {score:.1f})"
        claims.append(
            (f"GAP (-Goal Cond)'s error worse on the {best} than over all", verdict, evidence)
        )
    return claims


def plot_success(
    results: dict, models: tuple[str, ...], tasks: list[int], path: Path
) -> Path | None:
    """A bar chart of Figs. 6 or 7: per task one bar a system (its mean over seeds) with the
    pooled trials' Wilson interval, and a dot for each seed; None without two systems."""
    shown = [m for m in models if any((m, t) in results for t in tasks)]
    if len(shown) < 2:
        return None
    figure = Figure(figsize=(1.6 + 1.4 * len(tasks), 3.2))
    axes = figure.subplots()
    width = 0.8 / len(shown)
    for index, model in enumerate(shown):
        xs, means, errors = [], [], [[], []]
        for position, task in enumerate(tasks):
            if (model, task) not in results:
                continue
            found = cell(results[model, task])
            low, high = found.interval
            x = position + (index - (len(shown) - 1) / 2) * width
            xs.append(x)
            means.append(found.mean * 100)
            errors[0].append(max(found.mean - low, 0) * 100)
            errors[1].append(max(high - found.mean, 0) * 100)
            if len(found.rates) > 1:
                axes.plot([x] * len(found.rates), [r * 100 for r in found.rates], "k.", ms=3)
        axes.bar(xs, means, width, yerr=errors, capsize=2, label=LABELS.get(model, model))
    axes.set_xticks(range(len(tasks)), [f"Task {t}" for t in tasks])
    axes.set_ylabel("success rate (%)")
    axes.set_ylim(0, 118)  # room for the legend above a full bar
    axes.set_yticks(range(0, 101, 20))
    axes.set_title(TITLES.get(path.stem, ""), fontsize=9)
    axes.legend(fontsize=7, ncols=2, loc="upper left")
    figure.tight_layout()
    return save_figure(figure, path, dpi=120)
