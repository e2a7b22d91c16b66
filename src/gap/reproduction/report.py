"""`report.md` of a reproduction: our numbers next to the paper's expected outcomes."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from gap.experiments.reading import Reading, render
from gap.files import write_text
from gap.models.config import ModelConfig
from gap.reproduction.folder import ReproductionFolder
from gap.reproduction.presets import train_config
from gap.reproduction.seed_analysis import (
    LABELS,
    Versus,
    cell,
    error_claims,
    success_claims,
    versus_all,
)
from gap.reproduction.stage_clock import FOUND_DONE_SECONDS, HEARTBEAT_SECONDS
from gap.rig.callbacks import read_eval_log
from gap.runs import read_json, read_table
from gap.stats import wilson_interval

PAPER_SUCCESS = (
    "GAP best on every task, +10-20 points absolute over the comparisons on 3 of 4 tasks, "
    "the largest margin on Task 2; GAP (-Goal Cond) competitive on the door tasks (3, 4)."
)
PAPER_MODEL_ERROR = (
    "GAP's error is not the lowest over all 1,000 sequences but is by far the lowest on the "
    "best 10; GAP (-Goal Cond) gets worse on the best 10."
)
TASK_NAMES = {1: "push one block", 2: "push two blocks", 3: "close door", 4: "open door"}


def _every(steps: int) -> str:
    """'after every step' or 'every N steps': how often a protocol replans."""
    return "after every step" if steps == 1 else f"every {steps} steps"


def _pooled_rate(tables: list[Path], hit) -> str | None:
    """The success of the trials of ``tables`` (one a training seed) under ``hit(row)``,
    with its Wilson interval; None where a table or ``hit``'s column is missing."""
    if not tables or not all(table.is_file() for table in tables):
        return None
    rows = [row for table in tables for row in read_table(table)]
    try:
        hits = sum(bool(hit(row)) for row in rows)
    except KeyError:  # a Door-v1 table has no success_authors column
        return None
    low, high = wilson_interval(hits, len(rows))
    return f"{hits / len(rows):.0%} [{low:.0%}, {high:.0%}]"


def _diagnose_section(folder, task: int) -> list[str]:
    """`gap diagnose` on ``task``: its verdict, planning rows, probes and figure."""
    summary_file = folder.diagnosis(task) / "summary.json"
    if not summary_file.is_file():
        return []
    summary = read_json(summary_file)
    reading, config = Reading.from_dict(summary["reading"]), summary["config"]
    return [
        "",
        f"## `gap diagnose`: Task {task}",
        "",
        f"Task {task}, {config['trials']} trials per row, CEM with {config['samples']} samples"
        f" and replanning {_every(config.get('replan_every', 15))} in every row; probes on"
        f" {config['sequences']} random sequences from"
        f" {config['starts']} starts. The verdict of `gap diagnose`:",
        "",
        *[f"    {line}" for line in render(reading)],
        "",
        "| planner: dynamics + cost | success |",
        "|---|---|",
        *[f"| {name} | {rate:.0%} |" for name, rate in summary["planning"].items()],
        *_probe_rows(reading),
        "",
        f"![diagnose task {task}](diagnose/task{task}/diagnose.png)",
        "",
    ]


def _probe_rows(reading: Reading) -> list[str]:
    """The probes of `gap diagnose` per model as a table, then its scene check."""
    lines = [
        "",
        "| model | latent rollout / copy MSE, step 1 | step 15 | steps nearer than copying:"
        " task starts / held-out windows | shuffled-action gap"
        " | along its CEM plans / random sequences | cost vs task distance: predicted /"
        " encoder on true frames |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for label, model in reading.models.items():
        (first, last), (copy_first, copy_last) = model.rollout, model.copy
        closer = f"{model.steps_closer}/{model.steps}"
        closer += f" / {model.heldout[0]}/{model.heldout[1]}" if model.heldout else " / -"
        lines.append(
            f"| {label} | {first:.4f} / {copy_first:.4f} | {last:.4f} / {copy_last:.4f}"
            f" | {closer} | {model.shuffled_gap:+.1%} | {model.exploitation:.1f}x |"
            f" {model.cost_spearman:+.2f} / {model.encoder_spearman:+.2f} |"
        )
    scene = reading.scene
    if scene is None:
        return lines
    grid = ""
    if scene.grid:
        grid = " Over a grid of posed frames (the hand on a 7 x 7 grid, the door at 7 angles): "
        grid += ", ".join(f"{name} {rho:+.2f}" for name, rho in scene.grid.items()) + "."
    return [
        *lines,
        "",
        "Rank correlation of the pixel cost of the true final frames with the true task"
        f" distance, over the probes' random sequences: {scene.pixel_spearman:+.2f}"
        f" ({scene.blurred_pixel_spearman:+.2f} blurred).{grid}",
    ]


def shortfall_rows(out: Path, rows: list[Versus]) -> list[str]:
    """Each task where GAP is significantly below a rival, with `gap diagnose`'s reading of
    GAP there (diagnose/taskN/summary.json): its cost, its dynamics, or neither alone."""
    below: dict[int, list[str]] = {}
    for row in rows:
        if row.verdict == "does not hold":
            below.setdefault(row.task, []).append(LABELS.get(row.rival, row.rival))
    lines = []
    for task, rivals in below.items():
        summary_file = ReproductionFolder(out).diagnosis(task) / "summary.json"
        if not summary_file.is_file():
            continue
        reading = Reading.from_dict(read_json(summary_file)["reading"])
        label = next((name for name in reading.models if name.endswith("-gap")), None)
        if label is None:
            continue
        model = reading.models[label]
        weak = " and ".join(f"its {link}" for link in model.weak_links) or "neither link alone"
        lines.append(
            f"| {task} | {', '.join(rivals)} | {model.learned:.0%} | {model.simulated:.0%} |"
            f" {reading.oracle:.0%} | {weak} |"
        )
    if not lines:
        return []
    return [
        "### Where GAP is below a rival, and why",
        "",
        "`gap diagnose` plans each task with GAP's dynamics and cost, with GAP's cost on the"
        " true simulator, and with the oracle (its own trials and CEM; its sections below)."
        " A cost that fails even on the true simulator is the cost's fault; a cost that works"
        " there but not through the model is the dynamics'.",
        "",
        "| task | GAP significantly below | GAP's dynamics + cost | true simulator + GAP's"
        " cost | oracle | weak link of GAP |",
        "|---|---|---|---|---|---|",
        *lines,
    ]


def _objective(out: Path, model: str) -> str:
    """What a model's training objective was, from the config of its first run."""
    configs = sorted(ReproductionFolder(out).runs.glob(f"*-{model}/config.json"))
    if not configs:
        return "-"
    config = read_json(configs[0])["config"]
    if model == "rig":
        if config.get("plateau_patience", 0):  # stops early where its curve flattens
            return f"VAE + SAC, at most {config['steps']:,} env steps (RIG's learning curves)"
        return f"VAE + SAC, {config['steps']:,} env steps"
    model_config = ModelConfig.from_dict(config["model_config"])  # maps older fields too
    parts = []
    if model_config.consistency_weight > 0:
        scored = model_config.consistency_steps
        on = f" on {scored} random steps" if scored else ""
        parts.append(f"latent consistency {model_config.consistency_weight:g}{on}")
    if model_config.prediction_weight != 1.0:
        parts.append(f"prediction weight {model_config.prediction_weight:g}")
    if model_config.residual_dynamics:
        parts.append("residual dynamics")
    scale = model_config.dynamics_init_scale
    if scale == 0:
        parts.append("zero-initialised dynamics")
    elif scale != 1:
        parts.append(f"dynamics' last layer initialised at {scale:g} x He")
    if model_config.action_history > 0:
        parts.append(f"action history {model_config.action_history}")
    return "paper's + " + ", ".join(parts) if parts else "paper's"


PAPER_VIDEO = (
    "SVG+GAP and SVG+GAP (-Residual) have a lower per-step error than SVG on held-out"
    " goal-reaching trajectories (Fig. 8), GAP keeping the goal-relevant object sharp (Fig. 9)."
)


def _video_section(folder) -> list[str]:
    """Experiment 3 from ``video/error/video_error.csv``: per variant the best-sample MSE at
    the first, middle and last predicted step and PSNR / SSIM averaged over steps."""
    path = folder.video_error / "video_error.csv"
    if not path.is_file():
        return []
    table: dict[str, dict[str, list[tuple[float, float]]]] = {}
    for row in read_table(path):
        metrics = table.setdefault(row["variant"], {})
        metrics.setdefault(row["metric"], []).append((float(row["mean"]), float(row["se"])))
    steps = len(next(iter(table.values()))["mse_best"])
    shown = sorted({1, (steps + 1) // 2, steps})
    lines = [
        "| variant | " + " | ".join(f"MSE, step {s}" for s in shown) + " | PSNR | SSIM |",
        "|---" * (len(shown) + 3) + "|",
    ]
    for variant, metrics in table.items():
        mse = [f"{m:.4f} ± {e:.4f}" for m, e in (metrics["mse_best"][s - 1] for s in shown)]
        psnr = sum(m for m, _ in metrics["psnr_best"]) / steps
        ssim = sum(m for m, _ in metrics["ssim_best"]) / steps
        lines.append(f"| {variant} | " + " | ".join(mse) + f" | {psnr:.2f} | {ssim:.3f} |")
    return [
        "",
        "## Experiment 3: GAP inside a video model (paper §5.4, Figs. 8-9)",
        "",
        "Held-out goal-reaching windows (the goal is each window's last frame), best of"
        " the prior samples by MSE: per-step error, mean ± s.e. over windows.",
        "",
        *lines,
        "",
        "![per-step error](video/error/video_error.png)",
        "![predictions](video/error/video_predictions.png)",
        "",
        f"**Paper's expectation:** {PAPER_VIDEO}",
    ]


STAGE_TIMES = (
    "The wall time of each stage over all its runs: a stage cut off by a kill keeps the time"
    f" it had spent to within {HEARTBEAT_SECONDS:.0f} s, and the run that resumed it adds its own."
)


def _stage_minutes(seconds: float) -> str:
    """A stage's minutes, or that it was found done (its outputs were there, so it was not
    timed: a reproduction resumed in a folder that held them but no timings.json); a stage
    that ran for under 3 seconds reads "< 0.1" rather than 0.0."""
    if seconds <= FOUND_DONE_SECONDS:
        return "found done, not timed"
    return f"{seconds / 60:.1f}" if seconds >= 3.0 else "< 0.1"


def write_report(
    out: Path,
    preset,
    results: dict,
    timings: dict[str, float],
    diagnoses: dict[int, list[str]] | None = None,
    figures: Iterable[str] = (),
) -> Path:
    """Write ``out/report.md`` (atomically) from what the stages left in ``out`` (the
    figures among them: ``figures`` names the success charts drawn) and return its path."""
    folder = ReproductionFolder(out)
    models = [m for m in preset.models if any((m, t) in results for t in preset.tasks)]
    planners = models + (["oracle"] if preset.oracle_trials else [])
    rows = versus_all(out, results, models, list(preset.tasks))
    sections = [
        _title(preset, results, models, timings),
        _success_table(folder, preset, results, planners),
        _thresholds(folder, results, planners, list(preset.tasks)),
        *(["", f"![{name}]({name}.png)"] for name in figures),
        _verdicts(folder, results, rows, models, list(preset.tasks)),
        *(_diagnose_section(folder, task) for task in diagnoses or {}),
        _rig_section(folder),
        _model_error_section(folder, preset, models),
        _video_section(folder),
        _theorem_section(folder),
        ["", "## Time per stage", "", STAGE_TIMES, "", "| stage | minutes |", "|---|---|"],
        [f"| {name} | {_stage_minutes(seconds)} |" for name, seconds in timings.items()],
    ]
    write_text(folder.report, "\n".join(line for section in sections for line in section) + "\n")
    return folder.report


def _title(preset, results: dict, models: list[str], timings: dict[str, float]) -> list[str]:
    tasks = preset.tasks
    seeds = {m: max(len(results[m, t]) for t in tasks if (m, t) in results) for m in models}
    seeded = ", ".join(f"{m} {n}" for m, n in seeds.items() if n > 1)
    return [
        f"# GAP reproduction: `{preset.name}` preset",
        "",
        f"Data: {_budgets(preset)}; "
        f"models: {', '.join(preset.models)} (training preset `{preset.train}`); "
        f"{preset.eval_trials} trials per model, task and training seed"
        + (f" (training seeds: {seeded}; the others 1)" if seeded else "")
        + f". Time of the stages timed (see the end): {sum(timings.values()) / 60:.0f} min.",
    ]


def _success_table(folder, preset, results: dict, planners: list[str]) -> list[str]:
    """Experiment 2's table: each planner's success on each task."""
    tasks = preset.tasks
    lines = [
        "",
        "## Experiment 2: task success (paper §5.3, Figs. 6-7)",
        "",
        "Success rate with its 95 % Wilson interval (over several training seeds: their"
        " mean, the interval of the pooled trials and each seed's rate). Planning cost:"
        f" `{preset.cost}`"
        f" (see `gap eval --cost`); CEM {preset.cem.samples} x {preset.cem.iterations},"
        f" replanning {_every(preset.replan_every)} (`gap eval --replan-every`;"
        " the paper's: 15).",
        "",
        "| model | objective | " + " | ".join(f"Task {t}: {TASK_NAMES[t]}" for t in tasks) + " |",
        "|---" * (len(tasks) + 2) + "|",
    ]
    for planner in planners:
        cells = [
            cell(results[planner, t]).text() if (planner, t) in results else "-" for t in tasks
        ]
        objective = "simulator" if planner == "oracle" else _objective(folder.root, planner)
        lines.append(f"| {planner} | {objective} | " + " | ".join(cells) + " |")
    return lines


def _thresholds(folder, results: dict, planners: list[str], tasks: list[int]) -> list[str]:
    """Success under the other thresholds: Task 1 at 0.1, the door tasks at the code's."""

    def pooled(model: str, task: int, hit) -> str | None:
        count = len(results.get((model, task), []))
        return _pooled_rate(folder.trials(model, task, count), hit)

    lines = []
    loose = {m: pooled(m, 1, lambda row: float(row["final_distance"]) < 0.1) for m in planners}
    if 1 in tasks and any(loose.values()):
        lines += [
            "",
            "Task 1 at the main text's 0.1 threshold (the table uses the appendix's "
            "0.08): " + ", ".join(f"{m} {v}" for m, v in loose.items() if v) + ".",
        ]
    door = {
        (m, t): pooled(m, t, lambda row: int(row["success_authors"]))
        for m in planners
        for t in tasks
        if t in (3, 4)
    }
    if any(door.values()):
        lines += [
            "",
            "Tasks 3 and 4 under the authors' code's test, squared angle error < pi/6 (an"
            " error under 0.72 rad; the table uses the paper's text, within pi/6): "
            + ", ".join(f"{m} task {t} {v}" for (m, t), v in door.items() if v)
            + ".",
        ]
    return lines


def _verdicts(folder, results: dict, rows: list[Versus], models, tasks) -> list[str]:
    """GAP against each rival, the paper's claims, where GAP falls short, the episodes."""
    lines = ["", f"**Paper's expectation:** {PAPER_SUCCESS}", "", "**Ours:**", ""]
    lines += versus_table(rows) if rows else ["- (needs GAP and one comparison)"]
    claims = success_claims(rows, tasks) + error_claims(folder.model_error / "model_error.csv")
    if claims:
        lines += ["", "### The paper's claims", "", *claims_table(claims)]
    shortfalls = shortfall_rows(folder.root, rows)
    if shortfalls:
        lines += ["", *shortfalls]
    episodes = [
        f"[{m} task {t}](eval/{m}/task{t}/episodes.gif)"
        for m in models
        for t in tasks
        if (m, t) in results
    ]
    return [*lines, "", "Episodes (goal | actual | model's prediction): " + ", ".join(episodes)]


def versus_table(rows: list[Versus]) -> list[str]:
    """Markdown: GAP against each rival on each task, with its margin, verdict and test."""
    lines = [
        "| task | rival | GAP minus rival | GAP at or above? | test |",
        "|---|---|---|---|---|",
    ]
    return lines + [
        f"| {row.task} | {LABELS.get(row.rival, row.rival)} | {row.margin * 100:+.0f} points"
        f" | {row.verdict} | {row.test()} |"
        for row in rows
    ]


def claims_table(claims: list[tuple[str, str, str]]) -> list[str]:
    """Markdown: the paper's claims, each with its verdict here and the evidence."""
    lines = ["| the paper's claim | here | evidence |", "|---|---|---|"]
    return lines + [f"| {claim} | {verdict} | {evidence} |" for claim, verdict, evidence in claims]


def _rig_section(folder) -> list[str]:
    """Where each RIG run stopped, and its learning curve."""
    curves = sorted(folder.runs.glob("*-rig/learning_curve.png"))
    lines = ["", "## RIG's learning curves", ""] if curves else []
    for curve in curves:
        history = read_eval_log(curve.parent)
        lines += [
            f"{curve.parent.name}: stopped at {history[-1]['step']:,} SAC steps, mean"
            f" success of the periodic evaluation {history[-1]['success']:.0%} (best"
            f" {max(row['success'] for row in history):.0%}).",
            "",
            f"![{curve.parent.name}]({curve.relative_to(folder.root)})",
            "",
        ]
    return lines


def _model_error_section(folder, preset, models: list[str]) -> list[str]:
    """Experiment 1 from ``model-error/model_error.csv``: each model's image MSE per group."""
    table = folder.model_error / "model_error.csv"
    if not table.is_file():
        return []
    rows = [r for r in read_table(table) if r["step"] == "all"]
    groups = list(dict.fromkeys(r["group"] for r in rows))
    lines = ["| model | " + " | ".join(groups) + " |", "|---" * (len(groups) + 1) + "|"]
    for model in dict.fromkeys(r["model"] for r in rows):
        cells = [
            f"{float(r['mse_mean']):.4f} ± {float(r['mse_se']):.4f}"
            for g in groups
            for r in rows
            if r["model"] == model and r["group"] == g
        ]
        lines.append(f"| {model} | " + " | ".join(cells) + " |")
    no_images = "The inverse model (no image decoder) and RIG (no dynamics) predict no images."
    starts = "one start" if preset.error_starts == 1 else f"{preset.error_starts} starts"
    return [
        "",
        "## Experiment 1: where the model error falls (paper §5.2, Fig. 5)",
        "",
        f"Task 1, random action sequences from {starts}: per-step"
        " image MSE (mean ± s.e.) over all sequences and the best by true cost.",
        "",
        *lines,
        "",
        *([no_images, ""] if {"inverse", "rig"} & set(models) else []),
        "![model error](model-error/model_error.png)",
        "",
        f"**Paper's expectation:** {PAPER_MODEL_ERROR}",
    ]


def _theorem_section(folder) -> list[str]:
    if not (folder.theorem / "theorem.png").is_file():
        return []
    return [
        "",
        "## Theorem 1 study (paper §3.3, Fig. 2)",
        "",
        "![theorem](theorem/theorem.png)",
        "",
        "**Paper's expectation:** noise on the best decile hurts a lot, on the "
        "worst deciles hardly at all. Rates: `theorem/theorem.csv`.",
    ]


def _budgets(preset) -> str:
    """Each scene's episodes and training iterations."""
    parts = []
    for scene in ("blocks", "door"):
        iterations = train_config(preset, scene, "gap").iterations
        parts.append(f"{scene} {preset.episodes_for(scene):,} episodes, {iterations:,} iterations")
    own = ", each training seed on its own collection" if preset.collection_per_seed else ""
    budgets = "; ".join(parts)
    return f"random-policy episodes x {preset.steps} steps{own}, training iterations: {budgets}"
