"""`gap diagnose`'s reading of what it measured: the facts (which link of each model's
planning loop is weak, which cost cannot see the task, whether the planner exploits the
dynamics or keeps the scene still, whether the dynamics ignores its actions) as a
`Reading`, decided once by `read`, and `render` that says them in a few lines. The
measurements themselves (`Probes`, `SceneCheck`, the planning rows) are diagnose's."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Probes:
    """The dynamics probes of one model, over steps 1..H (per-step arrays of shape (H,))."""

    latent_rollout: np.ndarray
    latent_copy: np.ndarray
    true_actions: np.ndarray
    shuffled_actions: np.ndarray
    action_space: str  # "image" or "latent"
    cost_spearman: float  # predicted planning cost vs true final task distance
    encoder_spearman: float  # the encoder's cost on the true final frame vs the same
    # The latent rollout error and the copying-z_t error along the model's own CEM plan from
    # each start (replayed in the simulator), where the random-sequence probes above may not
    # reach: a planner that exploits the dynamics finds sequences the model predicts badly.
    plan_rollout: np.ndarray
    plan_copy: np.ndarray
    # From the run's last held-out evaluation (`gap train`), where it logged one: the steps
    # of its held-out windows (mid-episode, the hand moving) at which the rollout is nearer
    # the encoder than copying z_t, and the steps evaluated. None for older runs.
    heldout_steps_closer: int | None = None
    heldout_steps: int | None = None


@dataclass(frozen=True)
class SceneCheck:
    """How well an image cost on the true final frames ranks random sequences from the
    task's starts by their true final task distance (Spearman, mean over the starts), and
    in the door scene how well each cost ranks a grid of posed frames by the angle error."""

    pixel_spearman: float
    blurred_pixel_spearman: float
    # cost -> Spearman over the grid ("pixel", "blurred pixel", then each model's encoder)
    grid: dict[str, float] | None = None


# a cost whose rank correlation with the true task distance over random sequences stays
# below this cannot see the task (Door-v1's pixel cost: +0.09 and +0.02 over a grid of hand
# positions and door angles; Door-v2's +0.81 and +0.68; docs/envs.md)
BLIND_COST_SPEARMAN = 0.3
# the true-simulator row that scores final frames as an image planning cost scores predictions
SIMULATED_IMAGE_COST_ROWS = {"image-final": "sim + pixel", "image-blur": "sim + blurred pixel"}
# a link is weak where planning with it loses more than this share of the trials
WEAK_LINK_LOSS = 0.2
# along its own CEM plans a rollout this many times as far from the encoder as along random
# sequences: the planner exploits the dynamics
EXPLOITED = 2.0
# random sequences change the true frames' latents this many times more than the model's CEM
# plans do: the plans keep the scene still
STALLED_PLANS = 2.0
ACTION_BLIND_GAP = 0.02  # shuffled actions raise the error by less than this: action-blind


def simulated_row(label: str, cost: str) -> str:
    """The planning row that plans with ``label``'s ``cost`` on the true simulator."""
    return SIMULATED_IMAGE_COST_ROWS.get(cost, f"sim + {label} cost")


def weak_links(rates: dict[str, float], label: str, cost: str) -> list[str]:
    """Which of ``label``'s links are weak, from the planning rows' success ``rates``:
    "cost" (its cost on the true simulator loses to the oracle), "dynamics" (planning
    through the model loses to the true simulator with the same cost)."""
    simulated = rates[simulated_row(label, cost)]
    links = []
    if rates["oracle"] - simulated > WEAK_LINK_LOSS:
        links.append("cost")
    if simulated - rates[label] > WEAK_LINK_LOSS:
        links.append("dynamics")
    return links


@dataclass(frozen=True)
class ModelReading:
    """What the rows and probes say of one model."""

    learned: float  # success with its dynamics and cost
    simulated: float  # success with its cost on the true simulator
    weak_links: list[str]  # "cost", "dynamics"
    image_cost: bool  # it planned with an image cost (its simulator row is a pixel row)
    steps: int  # the probes' steps
    steps_closer: int  # steps of the probes' rollouts nearer the encoder than copying z_t
    rollout: tuple[float, float]  # the rollout's latent error at the first and last step
    copy: tuple[float, float]  # copying z_t's, at the same steps
    heldout: tuple[int, int] | None  # (steps closer, steps) on the trainer's held-out windows
    exploitation: float  # latent error along its CEM plans over that along random sequences
    plan_rollout: float
    plan_copy: float
    stalled: float  # latent change of random sequences over that of its plans
    plans_stall: bool  # its plans barely change the frames while its rollouts move
    shuffled_gap: float  # relative rise of the prediction error with shuffled actions
    action_space: str
    cost_spearman: float
    encoder_spearman: float
    grid_spearman: float | None
    blind_cost: bool  # its cost cannot see the task


@dataclass(frozen=True)
class Reading:
    """The facts of one diagnosis: the simulator rows, the scene check, and each model's."""

    oracle: float
    pixel: float
    blurred: float
    scene: SceneCheck | None
    blind_scene: bool  # the goal image barely shows the task
    models: dict[str, ModelReading]

    @classmethod
    def from_dict(cls, values: dict) -> Reading:
        """The reading a summary.json stores (`dataclasses.asdict` of one)."""
        models = {}
        for label, model in values["models"].items():  # JSON holds the tuples as lists
            pairs = {k: tuple(model[k]) for k in ("rollout", "copy", "heldout") if model[k]}
            models[label] = ModelReading(**{**model, **pairs})
        scene = values["scene"]
        return cls(
            oracle=values["oracle"],
            pixel=values["pixel"],
            blurred=values["blurred"],
            scene=None if scene is None else SceneCheck(**scene),
            blind_scene=values["blind_scene"],
            models=models,
        )


def read(
    rows: dict[str, dict],
    probes: dict[str, Probes],
    scene: SceneCheck | None = None,
    cost: str = "latent",
) -> Reading:
    """Decide the facts from the planning rows (each model's learned row planned with
    ``cost``), the probes and the scene check."""
    rates = {name: row["rate"] for name, row in rows.items()}
    pixel, blurred = rates["sim + pixel"], rates["sim + blurred pixel"]
    grid = scene.grid if scene is not None else None
    blind_scene = False
    if grid is not None:
        blind_scene = max(grid["pixel"], grid["blurred pixel"]) < BLIND_COST_SPEARMAN
    elif scene is not None and max(pixel, blurred) < 0.5:
        # over random sequences the pixel cost is called blind only where no image cost
        # planned either: those sequences may barely move what the task is about
        blind_scene = max(scene.pixel_spearman, scene.blurred_pixel_spearman) < BLIND_COST_SPEARMAN
    models = {
        label: _read_model(rates, label, probe, grid, cost) for label, probe in probes.items()
    }
    return Reading(rates["oracle"], pixel, blurred, scene, blind_scene, models)


def _read_model(rates, label: str, probe: Probes, grid, cost: str) -> ModelReading:
    simulated = rates[simulated_row(label, cost)]
    true_mean = probe.true_actions.mean()
    exploitation = probe.plan_rollout.mean() / max(probe.latent_rollout.mean(), 1e-12)
    stalled = probe.latent_copy.mean() / max(probe.plan_copy.mean(), 1e-12)
    seen = probe.encoder_spearman if grid is None else grid[label]
    heldout = None
    if probe.heldout_steps_closer is not None:
        heldout = (probe.heldout_steps_closer, probe.heldout_steps)
    return ModelReading(
        learned=rates[label],
        simulated=simulated,
        weak_links=weak_links(rates, label, cost),
        image_cost=cost in SIMULATED_IMAGE_COST_ROWS,
        steps=len(probe.latent_rollout),
        steps_closer=int((probe.latent_rollout < probe.latent_copy).sum()),
        rollout=(float(probe.latent_rollout[0]), float(probe.latent_rollout[-1])),
        copy=(float(probe.latent_copy[0]), float(probe.latent_copy[-1])),
        heldout=heldout,
        exploitation=float(exploitation),
        plan_rollout=float(probe.plan_rollout.mean()),
        plan_copy=float(probe.plan_copy.mean()),
        stalled=float(stalled),
        plans_stall=bool(
            stalled > STALLED_PLANS and probe.plan_rollout.mean() > probe.plan_copy.mean()
        ),
        shuffled_gap=float((probe.shuffled_actions.mean() - true_mean) / max(true_mean, 1e-12)),
        action_space=probe.action_space,
        cost_spearman=float(probe.cost_spearman),
        encoder_spearman=float(probe.encoder_spearman),
        grid_spearman=None if grid is None else float(grid[label]),
        blind_cost=bool(seen < BLIND_COST_SPEARMAN and (grid is not None or simulated < 0.5)),
    )


def render(reading: Reading) -> list[str]:
    """The reading in a few plain lines: the scene first, then per model its weakest link."""
    lines = [
        f"oracle {reading.oracle:.0%}, true simulator with the pixel cost {reading.pixel:.0%}"
        f" ({reading.blurred:.0%} blurred)"
    ]
    if reading.scene is not None:
        lines.append(_render_scene(reading.scene, reading.blind_scene))
    for label, model in reading.models.items():
        lines += _render_model(label, model, reading.oracle)
    return lines


def _render_scene(scene: SceneCheck, blind: bool) -> str:
    grid = scene.grid
    line = (
        f"  pixel cost of the true final frames vs the task distance: rank correlation"
        f" {scene.pixel_spearman:+.2f} ({scene.blurred_pixel_spearman:+.2f} blurred)"
        " over random sequences"
    )
    if grid is not None:
        line += f", {grid['pixel']:+.2f} ({grid['blurred pixel']:+.2f} blurred) over a grid"
        line += " of hand positions and door angles"
    if blind:
        line += ": the goal image barely shows the task, no image cost can plan it here"
    return line


def _render_model(label: str, model: ModelReading, oracle: float) -> list[str]:
    lines = [
        f"{label}: {model.learned:.0%} with its dynamics, {model.simulated:.0%} with its cost on"
        " the true simulator"
    ]
    if "cost" in model.weak_links:
        rho = f" (rank correlation with the task distance {model.encoder_spearman:+.2f})"
        lines.append(
            f"  weak cost: its cost on true frames loses {oracle - model.simulated:.0%}"
            " against the oracle" + ("" if model.image_cost else rho)
        )
    if "dynamics" in model.weak_links:
        lines.append(
            f"  weak dynamics: planning through it loses {model.simulated - model.learned:.0%}"
            " against the true simulator with the same cost"
        )
    heldout = ""
    if model.heldout is not None:
        closer, evaluated = model.heldout
        heldout = f"; on its trainer's held-out windows at {closer}/{evaluated} steps"
    steps = model.steps
    lines += [
        f"  rollout latents closer to the encoder than copying z_t at"
        f" {model.steps_closer}/{steps} steps from the task's starts"
        f" (step 1: {model.rollout[0]:.4f} vs {model.copy[0]:.4f};"
        f" step {steps}: {model.rollout[1]:.4f} vs {model.copy[1]:.4f}){heldout}",
        f"  along its own CEM plans the rollout is {model.exploitation:.1f}x as far from the"
        f" encoder as along random sequences ({model.plan_rollout:.4f}; copying z_t:"
        f" {model.plan_copy:.4f})"
        + (": the planner exploits the dynamics" if model.exploitation > EXPLOITED else ""),
    ]
    if model.plans_stall:
        lines.append(
            f"  its plans barely change the true frames: {model.stalled:.1f}x less latent change"
            " than random sequences, while its rollouts along them move farther than"
            " that (the planner picks sequences whose predicted progress does not happen)"
        )
    grid = ""
    if model.grid_spearman is not None:
        grid = f"; over the grid of posed frames: {model.grid_spearman:+.2f}"
    return [
        *lines,
        f"  shuffled actions raise its {model.action_space} error by {model.shuffled_gap:+.1%}"
        + (" (action-blind)" if model.shuffled_gap < ACTION_BLIND_GAP else ""),
        f"  predicted cost vs true task distance: rank correlation {model.cost_spearman:+.2f}"
        f" (its encoder on the true final frames: {model.encoder_spearman:+.2f}{grid})"
        + (": its cost cannot see the task" if model.blind_cost else ""),
    ]
