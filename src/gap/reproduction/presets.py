"""The presets of `gap reproduce`: what one reproduction runs, and each model's training."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from gap.env_ids import ENV_IDS
from gap.experiments.diagnose import DiagnoseConfig
from gap.planning.cem import CEMConfig
from gap.training.presets import PRESETS as TRAIN_PRESETS
from gap.training.presets import at_budget

SCENE_TASKS = {"blocks": (1, 2), "door": (3, 4)}
# The collection seed of each scene's one dataset where the seeds share it
SHARED_COLLECTION = {"blocks": 0, "door": 1}
# The paper's six systems (Figs. 6-7), in the order its figures show them.
ALL_MODELS = ("gap", "gap-no-goal", "gap-no-residual", "standard", "inverse", "rig")


@dataclass(frozen=True)
class ReproducePreset:
    """What one reproduction runs; `train` names the training preset of every model."""

    name: str
    episodes: int
    train: str
    eval_trials: int
    error_sequences: int
    steps: int = 50
    models: tuple[str, ...] = ("gap", "standard")
    iterations: int | None = None  # None: the training preset's own
    oracle_trials: int = 0
    error_starts: int = 1
    theorem_trials: int = 500
    tasks: tuple[int, ...] = (1, 2, 3, 4)
    workers: int = 2
    cem: CEMConfig = CEMConfig()  # the planner's settings in Experiment 2
    cost: str = "latent"  # the planning cost (gap.planning.latent_mpc.COSTS); paper: latent
    # actions executed of each plan before replanning in Experiment 2 (the paper's 15: one
    # replan per 30-step episode); `gap diagnose` keeps its own (`diagnose.replan_every`)
    replan_every: int = 15
    # `gap diagnose` of every model, on these tasks (one per scene), with these settings
    diagnose_tasks: tuple[int, ...] = ()
    diagnose: DiagnoseConfig = DiagnoseConfig()
    # Experiment 3 (`gap video train` preset of every SVG variant, and the prior samples per
    # held-out window of `gap video error`); `gap reproduce --no-video` skips the stage
    video: str = "quick"
    video_samples: int = 5
    # Scenes whose data and training budget differ from `episodes` and `iterations`:
    # scene -> (episodes, iterations); every model of the scene gets the same budget.
    scene_budgets: dict[str, tuple[int, int | None]] = field(default_factory=dict)
    # Scenes whose models' action history differs from the training preset's: scene -> K
    # (issue 55's 10-point rule: docs/departures.md, row 8)
    scene_action_history: dict[str, int] = field(default_factory=dict)
    # Training seeds: the models in `seeded` train with seeds 0..seeds-1, the rest with 0;
    # `rival_seeds`: GAP's best comparison on a task (by its first seed) gets `seeds` too.
    seeds: int = 1
    seeded: tuple[str, ...] = ("gap", "standard")
    rival_seeds: bool = False
    # each training seed s trains on its own collection, `gap collect --seed s` (data/scene-cS),
    # so that the spread over seeds includes the data; otherwise one per scene
    # (SHARED_COLLECTION) serves every seed
    collection_per_seed: bool = False
    rig: str | None = None  # RIG's preset (gap.rig.config.PRESETS); None: `train`'s name
    # the scene version collected, trained and played in, per scene (default: the current)
    env_ids: dict[str, str] = field(default_factory=lambda: dict(ENV_IDS))

    def seeds_of(self, model: str) -> tuple[int, ...]:
        """The training seeds ``model`` starts with (a rival may get more later)."""
        return tuple(range(self.seeds if model in self.seeded else 1))

    def scene_of_task(self, task: int) -> str:
        return next(scene for scene, tasks in SCENE_TASKS.items() if task in tasks)

    def task_env(self, task: int) -> str:
        """The scene version ``task`` is played in."""
        return self.env_ids[self.scene_of_task(task)]

    def collection(self, seed: int) -> int | None:
        """The collection seed training ``seed`` trains on; None: the scene's shared one."""
        return seed if self.collection_per_seed else None

    def budget(self, scene: str) -> tuple[int, int | None]:
        """(episodes, iterations) of ``scene``; iterations None: the training preset's own."""
        return self.scene_budgets.get(scene, (self.episodes, self.iterations))

    def episodes_for(self, scene: str) -> int:
        """Episodes collected and trained on in ``scene``."""
        return self.budget(scene)[0]


# Every setting beyond the paper is measured: docs/models.md, "Why the quick preset is what
# it is" (the table), and docs/history.md (the measurements and every demo).
QUICK = ReproducePreset(
    name="quick",
    episodes=400,
    train="quick",
    eval_trials=100,
    error_sequences=1000,
    replan_every=3,
    cost="latent-ramp",
    diagnose_tasks=(1, 2, 3, 4),
    diagnose=DiagnoseConfig(trials=10, samples=300, sequences=200, starts=2),
    scene_budgets={"blocks": (1600, 10_000), "door": (1600, 5000)},
    # the 8-action history is worth +17.25 points of the two models' block mean and +3 of
    # their door mean: the door takes the authors' none (docs/departures.md)
    scene_action_history={"door": 0},
)

PRESETS = {
    "quick": QUICK,
    # The paper's comparison (Figs. 5-7) at the quick budget: all six systems, its 200
    # trials, three training seeds of GAP, Standard and GAP's closest rivals on each task,
    # Experiment 1 from three starts and RIG until its learning curve flattens.
    "compare": replace(
        QUICK,
        name="compare",
        models=ALL_MODELS,
        eval_trials=200,
        error_starts=3,
        seeds=3,
        rival_seeds=True,
        collection_per_seed=True,
        rig="plateau",
    ),
    "paper": ReproducePreset(
        name="paper",
        episodes=2000,
        models=ALL_MODELS,
        train="paper",
        eval_trials=200,
        oracle_trials=20,
        error_sequences=1000,
        error_starts=5,
        diagnose_tasks=(1, 2, 3, 4),
        video="paper",
    ),
    "smoke": ReproducePreset(
        name="smoke",
        episodes=4,
        steps=35,
        train="smoke",
        eval_trials=2,
        error_sequences=12,
        theorem_trials=20,
        cem=CEMConfig(samples=40, elites=4),
        diagnose_tasks=(1,),
        diagnose=DiagnoseConfig(trials=2, samples=20, sequences=6, starts=1, workers=1),
        video="smoke",
        video_samples=2,
        scene_budgets={"blocks": (5, 4)},  # exercises a per-scene budget
    ),
}


def train_config(
    preset: ReproducePreset, scene: str, model: str, device: str = "auto", seed: int = 0
):
    """The TrainConfig of ``model`` in ``scene``: the training preset with the scene's budget
    and action history."""
    config = TRAIN_PRESETS[preset.train](model)
    episodes, iterations = preset.budget(scene)
    config = replace(config, device=device, episodes=episodes, seed=seed)
    if scene in preset.scene_action_history:
        history = preset.scene_action_history[scene]
        config = replace(config, model_config=replace(config.model_config, action_history=history))
    return config if iterations is None else at_budget(config, iterations)
