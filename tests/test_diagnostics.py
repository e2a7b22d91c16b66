"""The latent consistency term, the dynamics probes and the alternative planning costs."""

from __future__ import annotations

import json
from dataclasses import asdict, replace

import numpy as np
import pytest
import torch

from gap.errors import GapError
from gap.models import LossInputs, ModelConfig, build_model
from gap.models.diagnostics import (
    LatentErrors,
    latent_rollout_errors,
    shuffle_actions,
    shuffled_action_errors,
)
from gap.models.image_model import random_steps, take_steps

B, H = 4, 3


@pytest.fixture(scope="module")
def batch():
    g = torch.Generator().manual_seed(1)
    frames = torch.rand(B, H + 1, 3, 64, 64, generator=g)
    actions = torch.rand(B, H, 4, generator=g) * 2 - 1
    goal, start = torch.rand(B, 3, 64, 64, generator=g), torch.rand(B, 3, 64, 64, generator=g)
    return frames, actions, goal, start


def _model(name: str, weight: float = 1.0):
    torch.manual_seed(0)
    return build_model(name, ModelConfig(consistency_weight=weight))


@pytest.mark.parametrize("name", ["gap", "standard"])
def test_consistency_is_zero_on_the_posterior_and_positive_elsewhere(batch, name):
    frames, _, goal, start = batch
    model = _model(name)
    with torch.no_grad():
        means = model.posterior_means(frames[:, 1:], goal, start)
    assert float(model.consistency(means, frames[:, 1:], goal, start)) == 0.0
    shifted = means + 0.1
    expected = 0.01 * means.shape[-1]  # sum over dims of 0.1^2
    value = float(model.consistency(shifted, frames[:, 1:], goal, start))
    assert value == pytest.approx(expected, rel=1e-4)


def test_consistency_enters_the_loss_and_its_gradient_reaches_the_dynamics(batch):
    frames, actions, goal, start = batch
    with_term, without = _model("gap", 1.0), _model("gap", 0.0)
    out = with_term.loss(LossInputs(frames, actions, goal, start, H, sample=False))
    base = without.loss(LossInputs(frames, actions, goal, start, H, sample=False))
    assert "consistency" in out.terms and "consistency" not in base.terms
    difference = float((out.total - base.total).detach())
    assert difference == pytest.approx(float(out.terms["consistency"]), rel=1e-4)
    with_term.zero_grad()
    with_term.consistency(
        with_term.rollout(with_term.encode(frames[:, 0], goal).mean, actions),
        frames[:, 1:],
        goal,
        start,
    ).backward()
    grads = [p.grad for p in with_term.dynamics.parameters()]
    assert all(g is not None for g in grads) and sum(float(g.abs().sum()) for g in grads) > 0
    # the target is stop-gradient: the encoder gets gradient only through the rollout's start
    assert with_term.decoder.fc[0][0].weight.grad is None


def test_random_steps_takes_distinct_steps_of_each_sample_with_their_frames():
    latents = torch.arange(5 * 6, dtype=torch.float32).reshape(5, 6, 1)
    frames = latents[..., None, None].expand(5, 6, 3, 2, 2)
    index = random_steps(5, 6, 4, torch.Generator().manual_seed(0), "cpu")
    picked, picked_frames = take_steps(latents, index), take_steps(frames, index)
    assert picked.shape == (5, 4, 1) and picked_frames.shape == (5, 4, 3, 2, 2)
    for row in range(5):
        steps = picked[row, :, 0] - 6 * row
        assert len(set(steps.tolist())) == 4 and steps.min() >= 0 and steps.max() < 6
    assert torch.equal(picked_frames[:, :, 0, 0, 0], picked[..., 0])


def test_consistency_on_a_step_subset_scores_only_those_steps(batch):
    frames, actions, goal, start = batch
    torch.manual_seed(0)
    model = build_model("gap", ModelConfig(consistency_weight=1.0, consistency_steps=1))
    generator = torch.Generator().manual_seed(3)
    out = model.loss(LossInputs(frames, actions, goal, start, H, generator, sample=False))
    with torch.no_grad():
        rolled = model.rollout(model.encode(frames[:, 0], goal).mean, actions)
        targets = model.posterior_means(frames[:, 1:], goal, start)
        per_step = (rolled - targets).square().sum(-1)  # (B, H)
    generator = torch.Generator().manual_seed(3)
    order = torch.rand(B, H, generator=generator).argsort(dim=1)[:, :1]
    expected = per_step.gather(1, order).mean()
    assert float(out.terms["consistency"]) == pytest.approx(float(expected), rel=1e-4)
    assert float(out.terms["consistency"]) != pytest.approx(float(per_step.mean()), rel=1e-3)


def test_shuffled_actions_do_not_matter_to_a_model_that_ignores_them(batch):
    frames, actions, goal, start = batch
    model = _model("gap").eval()
    first = model.dynamics.net[0]
    with torch.no_grad():
        first.weight[:, model.latent_dim :] = 0.0  # the action columns: ignored by construction
    errors = shuffled_action_errors(model, frames, actions, goal, start)
    assert errors.gap == 0.0 and torch.equal(errors.true, errors.shuffled)
    with torch.no_grad():
        first.weight[:, model.latent_dim :] = 5.0  # actions now drive the latent
    assert shuffled_action_errors(model, frames, actions, goal, start).gap != 0.0


def test_shuffle_gives_no_sample_its_own_actions(batch):
    _, actions, _, _ = batch
    shuffled = shuffle_actions(actions)
    assert not any(torch.equal(shuffled[i], actions[i]) for i in range(B))
    assert sorted(map(tuple, shuffled[:, 0].tolist())) == sorted(map(tuple, actions[:, 0].tolist()))


def test_latent_errors_against_copying(batch):
    frames, actions, goal, start = batch
    model = _model("standard").eval()
    still = frames[:, :1].expand_as(frames)  # a scene that does not move
    errors = latent_rollout_errors(model, still, actions, goal, start)
    assert torch.equal(errors.copy, torch.zeros(H))  # copying z_t is exact here
    assert bool((errors.rollout > 0).all())  # an untrained rollout is not
    assert errors.steps_closer == 0
    moving = latent_rollout_errors(model, frames, actions, goal, start)
    assert bool((moving.copy > 0).all())
    # a rollout that lands on the encoder's means is nearer than copying wherever frames move
    means = model.posterior_means(frames, goal, start)
    exact = LatentErrors(
        rollout=torch.zeros(H), copy=(means[:, :1] - means[:, 1:]).square().mean((0, 2))
    )
    assert exact.steps_closer == H


def test_prediction_weight_zero_decodes_only_the_first_frame(batch):
    frames, actions, goal, start = batch
    paper, latent_only = _model("gap", 0.0), build_model("gap", ModelConfig(prediction_weight=0))
    latent_only.load_state_dict(paper.state_dict())
    out = latent_only.loss(LossInputs(frames, actions, goal, start, H, sample=False))
    assert "pred" not in out.terms
    residual = goal - frames[:, 0]
    with torch.no_grad():
        z = latent_only.encode(frames[:, 0], goal).mean
        sse = (latent_only.decode(z) - residual).square().sum(dim=(1, 2, 3)).mean()
    assert float(out.terms["recon"]) == pytest.approx(float(sse), rel=1e-5)
    # weight 1 is the paper's mean over h = 0..H
    with torch.no_grad():
        full = paper.loss(LossInputs(frames, actions, goal, start, H, sample=False))
    assert float(full.total) == pytest.approx(
        float((full.terms["recon"] + H * full.terms["pred"]) / (H + 1) + 1e-3 * full.terms["kl"]),
        rel=1e-5,
    )


def test_paper_preset_keeps_the_papers_objective_and_planner():
    from gap.planning.cem import CEMConfig
    from gap.reproduction.presets import PRESETS as REPRODUCE
    from gap.training.presets import paper

    for name in ("gap", "standard", "gap-no-goal", "gap-no-residual"):
        config = paper(name)
        assert config.model_config == ModelConfig(dynamics_init="default")
        assert config.model_config.consistency_weight == 0.0
        assert config.model_config.prediction_weight == 1.0
        assert not config.model_config.residual_dynamics
        assert config.model_config.dynamics_init_scale == 1.0
        widths = [layer.out_features for layer in build_model(name).dynamics.net[:-1:2]]
        assert widths == [128, 128, 128]  # the appendix's FC 128, 128, 128
        assert (config.iterations, config.batch_size, config.lr) == (300_000, 32, 1e-4)
        assert (config.horizon_every, config.horizon_cap, config.chunk_length) == (50_000, 10, 30)
    preset = REPRODUCE["paper"]
    assert preset.cost == "latent" and preset.cem == CEMConfig() and preset.replan_every == 15
    assert (preset.cem.samples, preset.cem.elites, preset.cem.iterations) == (1000, 10, 3)


# ---- the action history option -------------------------------------------------------------


@pytest.mark.parametrize("residual", [False, True])
def test_action_history_rollout_cost_equals_stepping_with_windows(residual):
    from gap.models.blocks import Dynamics

    torch.manual_seed(0)
    dynamics = Dynamics(256, 4, residual=residual, history=3).eval()
    g = torch.Generator().manual_seed(2)
    z, target = torch.randn(5, 256, generator=g), torch.randn(5, 256, generator=g)
    actions = torch.rand(5, 6, 4, generator=g) * 2 - 1
    history = torch.rand(5, 3, 4, generator=g) * 2 - 1
    full = torch.cat([history, actions], dim=1)
    state, expected = z, torch.zeros(5)
    with torch.no_grad():
        for h in range(6):  # the window a_{h-3..h}, oldest first
            state = dynamics(state, full[:, h : h + 4].reshape(5, -1))
            expected += (state - target).square().mean(-1) / 6
        fast = dynamics.rollout_cost(z, actions, target, history=history)
        at_rest = dynamics.rollout_cost(z, actions, target)
        zeros = dynamics.rollout_cost(z, actions, target, history=torch.zeros(5, 3, 4))
    torch.testing.assert_close(fast, expected, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(at_rest, zeros)
    assert not torch.allclose(fast, at_rest)  # the history is used


def test_history_batches_hold_the_actions_before_the_window():
    from gap.data.dataset import Dataset
    from gap.training.batches import SubTrajectorySampler

    steps = 34
    actions = np.zeros((2, steps, 4), np.float32)
    actions[..., 0] = np.arange(1, steps + 1)  # action j is worth j + 1 (0 marks padding)
    frames = np.zeros((2, steps + 1, 64, 64, 3), np.uint8)
    sampler = SubTrajectorySampler(Dataset("gap/Blocks-v0", frames, actions), 30, history=4)
    batch = sampler.sample(64, 3, np.random.default_rng(0))
    first = batch.chunk_start + batch.offset
    for row, start in enumerate(first):
        expected = [j + 1 if j >= 0 else 0 for j in range(start - 4, start)]
        assert batch.history[row, :, 0].tolist() == expected
    assert (first < 4).any()  # some windows start before 4 actions have been taken


def test_planner_pads_a_short_history_with_rest():
    from gap.planning.cem import CEMConfig
    from gap.planning.latent_mpc import LatentPlanner

    model = build_model("gap", ModelConfig(action_history=3))
    planner = LatentPlanner(model, CEMConfig(samples=4, elites=2))
    executed = np.ones((2, 1, 4), np.float32)
    past = planner._history(executed)
    assert past.shape == (2, 3, 4)
    assert past[:, :2].abs().sum() == 0 and bool((past[:, 2] == 1).all())
    assert planner._history(np.zeros((2, 0, 4), np.float32)).abs().sum() == 0


def test_episodes_pass_the_executed_actions_to_a_history_model():
    from gap.envs import make_task_env
    from gap.planning.cem import CEMConfig, make_generator
    from gap.planning.episodes import MPCConfig, run_episodes
    from gap.planning.latent_mpc import LatentPlanner

    torch.manual_seed(0)
    planner = LatentPlanner(
        build_model("standard", ModelConfig(action_history=3)), CEMConfig(samples=8, elites=2)
    )
    seen = []
    plan = planner.plan

    def recording_plan(envs, observations, starts, generator, history=None):
        seen.append(history.copy())
        return plan(envs, observations, starts, generator, history)

    planner.plan = recording_plan
    env = make_task_env(1)
    try:
        records = run_episodes(
            [env], planner, [5], MPCConfig(replan_every=4, episode_steps=8), make_generator(0)
        )
    finally:
        env.close()
    assert len(records) == 1 and [h.shape for h in seen] == [(1, 0, 4), (1, 4, 4)]
    assert np.abs(seen[1]).sum() > 0  # the first plan's actions, as executed


def test_collapse_warning_flags_a_model_that_predicts_the_goal_whatever_it_is_given(
    tiny_blocks_dataset,
):
    import contextlib

    from gap.training.evaluation import HeldOutEvaluator, collapse_warning

    model = _model("gap").eval()
    evaluator = HeldOutEvaluator(
        tiny_blocks_dataset, model, 30, 3, 8, torch.device("cpu"), contextlib.nullcontext
    )
    assert collapse_warning(evaluator.evaluate(model), 5, final=True) is None  # untrained, varied
    last = model.decoder.deconvs[-1]
    with torch.no_grad():  # a zero residual for every input: the prediction is the goal image
        last.weight.zero_()
        last.bias.zero_()
        model.dynamics.net[0].weight[:, model.latent_dim :] = 0.0
    metrics = evaluator.evaluate(model)
    assert metrics["heldout/image_mse"] == pytest.approx(metrics["heldout/baseline_goal_mse"])
    assert "the held-out predictions are the goal image" in collapse_warning(metrics, 5, True)
    assert "still on the goal-image plateau" in collapse_warning(metrics, 5, final=False)


# ---- the dynamics' output init scale -------------------------------------------------------


def test_zero_init_residual_dynamics_starts_as_a_copy_and_still_learns():
    torch.manual_seed(0)
    he = build_model("gap", ModelConfig(residual_dynamics=True, action_history=8))
    torch.manual_seed(0)
    zero = build_model(
        "gap", ModelConfig(residual_dynamics=True, action_history=8, dynamics_init_scale=0.0)
    )
    g = torch.Generator().manual_seed(1)
    z = torch.randn(6, 256, generator=g) * 0.3
    actions = torch.rand(6, 15, 4, generator=g) * 2 - 1
    history = torch.rand(6, 8, 4, generator=g) * 2 - 1
    rolled = zero.rollout(z, actions, history)
    assert torch.equal(rolled, z.unsqueeze(1).expand_as(rolled))
    grown = he.rollout(z, actions, history)[:, -1].square().mean().sqrt()
    assert grown > 100 * z.square().mean().sqrt()  # the He-initialised rollout blows up
    (rolled[:, -1].sum() + zero.rollout(z, actions, history).square().sum()).backward()
    output = zero.dynamics.net[-1]
    assert isinstance(output, torch.nn.Linear) and not output.weight.any()
    assert output.weight.grad.abs().sum() > 0  # zero weights, but the gradient reaches them


def test_dynamics_init_scale_shrinks_the_he_output_layer_and_old_run_configs_still_load():
    configs = {s: ModelConfig(residual_dynamics=True, dynamics_init_scale=s) for s in (1, 0.03)}
    layers = {}
    for scale, config in configs.items():
        torch.manual_seed(0)
        layers[scale] = build_model("standard", config).dynamics.net[-1].weight
    assert torch.allclose(layers[0.03], 0.03 * layers[1])  # the same draw, scaled
    assert ModelConfig.from_dict({"zero_init_dynamics": True}).dynamics_init_scale == 0
    assert ModelConfig.from_dict({"zero_init_dynamics": False}).dynamics_init_scale == 1
    with pytest.raises(GapError, match="dynamics_init_scale"):
        ModelConfig(dynamics_init_scale=2.0)


def test_plan_probe_of_a_copying_dynamics_is_the_copy_error_along_its_plan():
    from gap.experiments.diagnose import DiagnoseConfig, probe_models

    torch.manual_seed(0)
    config = ModelConfig(residual_dynamics=True, dynamics_init_scale=0.0)  # z_{t+h} = z_t
    model = build_model("standard", config).eval()
    settings = DiagnoseConfig(task=1, samples=12, sequences=3, starts=1, workers=1)
    probes, _ = probe_models({"copy": model}, settings, "cpu")
    probe = probes["copy"]
    assert probe.plan_rollout.shape == probe.plan_copy.shape == (15,)
    np.testing.assert_allclose(probe.plan_rollout, probe.plan_copy, rtol=1e-6)
    np.testing.assert_allclose(probe.latent_rollout, probe.latent_copy, rtol=1e-6)
    assert probe.plan_copy[-1] > 0  # the plan moved the arm: the frames changed


def test_a_diagnosis_row_stored_before_a_planner_field_existed_is_reused(tmp_path, monkeypatch):
    import json
    from dataclasses import asdict

    import gap.experiments.diagnose as diagnose_module
    from gap.experiments.diagnose import DiagnoseConfig, _run_row
    from gap.experiments.evaluate import EvalConfig
    from gap.planning.cem import CEMConfig
    from gap.planning.episodes import MPCConfig
    from gap.reproduction.stages import same_protocol

    config = DiagnoseConfig(task=1, trials=2, samples=20)
    current = EvalConfig(
        task=1,
        trials=2,
        batch=10,
        videos=0,
        cem=CEMConfig(samples=20, elites=10),
        mpc=MPCConfig(replan_every=config.replan_every),
    )
    stored = asdict(current)
    del stored["env_id"]  # a summary from before this field existed
    # ... and from before these planner options were removed, each off
    stored.update(disagreement=0.0, dynamics="model", warm_start=False)
    stored["cem"] = {**stored["cem"], "noise_beta": 0.0}
    (tmp_path / "summary.json").write_text(json.dumps({"config": stored, "successes": 1}))
    evaluated = []
    monkeypatch.setattr(diagnose_module, "evaluate", lambda *args: evaluated.append(args))
    assert _run_row(None, "row", config, tmp_path, 10)["successes"] == 1
    assert not evaluated
    other = {"config": {**stored, "disagreement": 3.0}, "successes": 1}
    (tmp_path / "summary.json").write_text(json.dumps(other))
    _run_row(None, "row", config, tmp_path, 10)  # another weight: planned again
    assert len(evaluated) == 1
    # gap reproduce's check of a stored evaluation alike
    played = replace(current, env_id="gap/Blocks-v0")
    assert same_protocol(stored, played)
    assert not same_protocol({**stored, "disagreement": 3.0}, played)
    assert not same_protocol({**stored, "warm_start": True}, played)
    assert not same_protocol({**stored, "cem": {**stored["cem"], "noise_beta": 1.0}}, played)


def test_rank_correlation_skips_candidates_a_screened_cost_left_unscored():
    from gap.experiments.diagnose import _spearman

    predicted = np.array([0.1, 0.2, np.inf, 0.3, np.inf])
    true = np.array([1.0, 2.0, 0.0, 3.0, 9.0])
    assert _spearman(predicted, true) == 1.0
    assert _spearman(np.array([np.inf, 0.1, np.inf]), true[:3]) == 0.0  # one pair left


def test_verdict_names_plans_that_keep_the_scene_still_only_when_they_do():
    from gap.experiments.reading import Probes, read, render

    steps = np.linspace(0.1, 1.0, 15)
    rows = {
        "oracle": {"rate": 1.0},
        "sim + pixel": {"rate": 0.7},
        "sim + blurred pixel": {"rate": 1.0},
        "sim + m cost": {"rate": 0.7},
        "m": {"rate": 0.1},
    }

    def probe(plan_copy):
        return Probes(
            latent_rollout=0.8 * steps,
            latent_copy=steps,
            true_actions=steps,
            shuffled_actions=1.2 * steps,
            action_space="image",
            cost_spearman=0.2,
            encoder_spearman=0.1,
            plan_rollout=steps,
            plan_copy=plan_copy,
        )

    still = render(read(rows, {"m": probe(0.1 * steps)}, cost="latent-ramp"))
    moving = render(read(rows, {"m": probe(0.9 * steps)}, cost="latent-ramp"))
    assert any("its plans barely change the true frames: 10.0x" in line for line in still)
    assert not any("barely change" in line for line in moving)


def test_verdict_names_a_scene_or_a_cost_that_cannot_see_the_task():
    from gap.experiments.reading import Probes, Reading, SceneCheck, read, render

    steps = np.linspace(0.1, 1.0, 15)
    rows = {
        "oracle": {"rate": 1.0},
        "sim + pixel": {"rate": 0.1},
        "sim + blurred pixel": {"rate": 0.1},
        "sim + m cost": {"rate": 0.9},
        "m": {"rate": 0.8},
    }

    def probe(encoder_spearman):
        return Probes(
            latent_rollout=steps,
            latent_copy=steps,
            true_actions=steps,
            shuffled_actions=steps,
            action_space="image",
            cost_spearman=0.5,
            encoder_spearman=encoder_spearman,
            plan_rollout=steps,
            plan_copy=steps,
        )

    weak = {**rows, "sim + m cost": {"rate": 0.2}}
    blind = render(read(weak, {"m": probe(0.1)}, SceneCheck(0.05, 0.12)))
    seeing = render(read(rows, {"m": probe(0.7)}, SceneCheck(0.81, 0.6)))
    assert any(
        "+0.05 (+0.12 blurred) over random sequences: the goal image barely" in line
        for line in blind
    )
    assert any("its cost cannot see the task" in line for line in blind)
    assert not any("barely shows" in line or "cannot see" in line for line in seeing)
    assert any("rank correlation +0.81" in line for line in seeing)
    # a low correlation over random sequences is no verdict where that cost planned
    planned = render(read(rows, {"m": probe(0.1)}, SceneCheck(0.05, 0.12)))
    assert not any("cannot see" in line for line in planned)
    # over the door's grid of posed frames the correlation decides, whatever the rows say
    grid = {"pixel": 0.89, "blurred pixel": 0.88, "m": 0.1}
    posed = render(read(rows, {"m": probe(0.7)}, SceneCheck(0.05, 0.12, grid)))
    assert not any("barely shows" in line for line in posed)
    assert any(
        "over the grid of posed frames: +0.10): its cost cannot see" in line for line in posed
    )
    # what summary.json stores is the reading itself, and it renders the same lines
    for reading in (read(weak, {"m": probe(0.1)}, SceneCheck(0.05, 0.12, grid)), read(rows, {})):
        stored = json.loads(json.dumps(asdict(reading)))
        assert Reading.from_dict(stored) == reading
        assert render(Reading.from_dict(stored)) == render(reading)
    assert read(weak, {"m": probe(0.1)}).models["m"].weak_links == ["cost"]


@pytest.mark.parametrize(("env_id", "sees"), [("gap/Door-v2", True), ("gap/Door-v1", False)])
def test_the_scene_grid_finds_the_pixel_cost_tracking_the_door_angle_in_door_v2_only(env_id, sees):
    from gap.experiments.diagnose import DiagnoseConfig, scene_grid
    from gap.experiments.reading import BLIND_COST_SPEARMAN

    grid = scene_grid({}, DiagnoseConfig(task=3, starts=1, env_id=env_id), "cpu")
    assert set(grid) == {"pixel", "blurred pixel"}
    # the issue's prototype measured +0.81 for Door-v2's design and +0.09 for Door-v1
    assert (grid["pixel"] > 0.6) == sees and (grid["pixel"] < BLIND_COST_SPEARMAN) != sees


def test_the_scene_grid_is_none_in_the_block_scene():
    from gap.experiments.diagnose import DiagnoseConfig, scene_grid

    assert scene_grid({}, DiagnoseConfig(task=1, starts=1), "cpu") is None
