"""The dynamics ensemble: its disagreement, its training and its planning penalty."""

from __future__ import annotations

import pytest
import torch

from gap.errors import GapError
from gap.models import ModelConfig, build_model
from gap.models.ensemble import DynamicsEnsemble, load_ensemble, save_ensemble
from gap.planning.cem import CEMConfig
from gap.planning.latent_mpc import LatentPlanner, penalised_rollout_cost
from gap.training.ensemble import EnsembleConfig, RunData, train_ensemble

L, A, K = 256, 4, 8


def _ensemble(members: int = 3, seed: int = 0) -> DynamicsEnsemble:
    torch.manual_seed(seed)
    ensemble = DynamicsEnsemble(members, L, A, history=K)
    for member in ensemble.members:  # away from the identity they all start at
        torch.nn.init.normal_(member.net[-1].weight, std=0.05)
    return ensemble


def _inputs(rows: int = 5, horizon: int = 6):
    g = torch.Generator().manual_seed(3)
    z = torch.randn(rows, L, generator=g)
    actions = torch.rand(rows, horizon, A, generator=g) * 2 - 1
    history = torch.rand(rows, K, A, generator=g) * 2 - 1
    return z, actions, history


def _same_weights(first: torch.nn.Module, second: torch.nn.Module) -> bool:
    mine, theirs = first.state_dict(), second.state_dict()
    return mine.keys() == theirs.keys() and all(torch.equal(mine[k], theirs[k]) for k in mine)


def test_identical_members_do_not_disagree_and_different_ones_do():
    ensemble = _ensemble().requires_grad_(False)
    z, actions, history = _inputs()
    spread = ensemble.disagreement(z, actions, "mean", history)
    assert spread.shape == (5,) and bool((spread > 0).all())
    for member in ensemble.members[1:]:
        member.load_state_dict(ensemble.members[0].state_dict())
    same = ensemble.disagreement(z, actions, "mean", history)
    assert float(same.abs().max()) < 1e-9 * float(spread.min())  # zero up to rounding


def test_fast_disagreement_is_the_variance_of_the_members_rollouts_weighted_by_step():
    ensemble = _ensemble()
    z, actions, history = _inputs()
    with torch.no_grad():
        per_step = ensemble.rollouts(z, actions, history).var(dim=0, unbiased=False).mean(-1)
        mean, final, ramp = (
            ensemble.disagreement(z, actions, weighting, history)
            for weighting in ("mean", "final", "ramp")
        )
    torch.testing.assert_close(mean, per_step.mean(dim=1))
    torch.testing.assert_close(final, per_step[:, -1])
    weights = torch.arange(1.0, 7.0)
    torch.testing.assert_close(ramp, per_step @ weights / weights.sum())


def test_an_ensemble_needs_two_members():
    with pytest.raises(GapError, match="at least 2 members"):
        DynamicsEnsemble(1, L, A, history=K)


def test_the_penalty_adds_the_weighted_disagreement_to_the_models_cost():
    torch.manual_seed(0)
    model = build_model("gap", ModelConfig(action_history=K)).eval()
    ensemble = _ensemble()
    z, actions, history = _inputs()
    target = torch.randn(1, L).expand(5, L)

    def base(z, actions, target, history=None):
        return model.rollout_cost(z, actions, target, "ramp", history)

    penalised = penalised_rollout_cost(base, ensemble, 2.5, "ramp")
    with torch.no_grad():
        expected = base(z, actions, target, history) + 2.5 * ensemble.disagreement(
            z, actions, "ramp", history
        )
        torch.testing.assert_close(penalised(z, actions, target, history=history), expected)


def test_ensemble_cost_is_the_mean_of_its_members_rollout_costs():
    ensemble = _ensemble()
    z, actions, history = _inputs()
    target = torch.randn(5, L)
    with torch.no_grad():
        paths = ensemble.rollouts(z, actions, history)  # (K, R, H, L)
        distances = (paths - target[:, None]).square().mean(dim=-1)  # (K, R, H)
        expected = distances.mean(dim=(0, 2))
        torch.testing.assert_close(
            ensemble.rollout_cost(z, actions, target, "mean", history), expected
        )


def test_planning_through_members_that_copy_the_model_plans_as_the_model_does():
    torch.manual_seed(0)
    config = ModelConfig(action_history=K, residual_dynamics=True, dynamics_init_scale=0.5)
    model = build_model("gap", config).eval()
    ensemble = DynamicsEnsemble(2, L, A, history=K)
    for member in ensemble.members:
        member.load_state_dict(model.dynamics.state_dict())
    cem = CEMConfig(samples=20, elites=2)
    own = LatentPlanner(model, cem, cost="latent-ramp")
    members = LatentPlanner(model, cem, cost="latent-ramp", ensemble=ensemble, dynamics="ensemble")
    z, actions, history = _inputs()
    target = torch.randn(5, L)
    with torch.no_grad():
        torch.testing.assert_close(
            members.rollout_cost(z, actions, target, history=history),
            own.rollout_cost(z, actions, target, history=history),
        )
    with pytest.raises(GapError, match="unknown dynamics"):
        LatentPlanner(model, cem, dynamics="members")


def test_the_planner_refuses_a_penalty_it_cannot_compute():
    model = build_model("gap", ModelConfig(action_history=K))
    cem = CEMConfig(samples=20, elites=2)
    with pytest.raises(GapError, match="needs a dynamics ensemble"):
        LatentPlanner(model, cem, disagreement=1.0)
    with pytest.raises(GapError, match="needs a dynamics ensemble"):
        LatentPlanner(model, cem, cost="image-final", ensemble=_ensemble(), disagreement=1.0)
    with pytest.raises(GapError, match="needs a dynamics ensemble"):
        LatentPlanner(model, cem, dynamics="ensemble")
    with pytest.raises(GapError, match="fp32 only"):
        LatentPlanner(model, cem, precision="bf16", ensemble=_ensemble(), dynamics="ensemble")
    with pytest.raises(GapError, match="at least 0"):
        LatentPlanner(model, cem, disagreement=-1.0)


@pytest.fixture(scope="module")
def trained(tiny_blocks_dataset):
    torch.manual_seed(0)
    model = build_model("gap", ModelConfig(action_history=2, dynamics_init_scale=0.0))
    data = RunData(chunk_length=30, episodes=None, held_out_fraction=0.2, episode_goal_fraction=0)
    config = EnsembleConfig(
        members=2, windows=8, iterations=60, batch_size=8, horizon=4, eval_windows=8
    )
    first = train_ensemble(model, tiny_blocks_dataset, data, config, torch.device("cpu"), False)
    again = train_ensemble(model, tiny_blocks_dataset, data, config, torch.device("cpu"), False)
    return model, first, again


def test_members_fit_their_windows_better_than_copying_and_train_reproducibly(trained):
    _, (ensemble, info), (other, other_info) = trained
    assert info["horizon"] == 4 and len(info["held_out"]["members"]) == 4
    train = info["train"]
    assert train["members"][-1] < train["copy"][-1]  # they learned the latent motion
    assert info["held_out"]["disagreement"][-1] > 0
    assert info == other_info
    assert _same_weights(ensemble, other)


def test_a_saved_ensemble_loads_back_and_a_missing_one_is_a_clear_error(trained, tmp_path):
    _, (ensemble, info), _ = trained
    save_ensemble(tmp_path / "ensemble.pt", ensemble, info)
    loaded = load_ensemble(tmp_path)
    assert _same_weights(ensemble, loaded)
    with pytest.raises(GapError, match="gap ensemble --run"):
        load_ensemble(tmp_path / "elsewhere")
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "ensemble.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(GapError, match="cannot read a dynamics ensemble"):
        load_ensemble(tmp_path / "broken")


def test_an_ensemble_refuses_data_other_than_the_models(tiny_blocks_dataset):
    model = build_model("gap", ModelConfig(action_history=2))
    data = RunData(30, None, 0.2, 0.0, fingerprint="0123456789abcdef")
    config = EnsembleConfig(members=2, windows=8, iterations=1, batch_size=8, horizon=4)
    with pytest.raises(GapError, match="not the data the model was trained on"):
        train_ensemble(model, tiny_blocks_dataset, data, config, torch.device("cpu"), False)
