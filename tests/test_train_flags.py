"""`gap train`'s flags: one table (`gap.commands.train.OPTIONS`) makes the parser, builds the
configs and refuses, in one line, a flag the chosen model does not use (issue 56)."""

from __future__ import annotations

from dataclasses import fields, replace

import pytest

from gap.cli import build_parser, main
from gap.commands.train import (
    LATENT,
    OPTIONS,
    build_config,
    build_rig_config,
    refuse_flags_that_do_not_apply,
)
from gap.models.config import ModelConfig
from gap.rig.config import PRESETS as RIG_PRESETS
from gap.rig.config import RigConfig
from gap.training.config import TrainConfig
from gap.training.presets import PRESETS, at_budget

# every flag the issue names for rig, one at its default value (--nproc 1)
NOT_RIG_S = (
    "--consistency 1 --consistency-steps 1 --prediction-weight 1 --action-history 1"
    " --residual-dynamics on --dynamics-init-scale 1 --dynamics-init he --start-offsets random"
    " --horizon-every 1 --horizon-cap 3 --beta 1 --snapshot-every 1"
    " --precision fp32 --nproc 1"
)


def parse(line: str):
    """The arguments of `gap train --data D --out O LINE`, as the command line parses them."""
    return build_parser("train").parse_args(["train", "--data", "D", "--out", "O", *line.split()])


def run_main(capsys, tmp_path, line: str) -> tuple[int, list[str]]:
    """`gap train LINE` on data that does not exist: its exit code and its stderr lines."""
    out = tmp_path / "run"
    data = ["--data", str(tmp_path / "none"), "--out", str(out)]
    try:
        code = main(["train", *data, *line.split()])
    except SystemExit as exit:  # argparse's own errors
        code = exit.code
    assert not out.exists()  # refused before any folder is written
    return code, capsys.readouterr().err.strip().splitlines()


def test_the_issue_s_gap_command_line_builds_the_config_it_built_before():
    args = parse(
        "--model gap --preset quick --iterations 5000 --residual-dynamics off"
        " --dynamics-init default --dynamics-init-scale 1 --action-history 0 --beta 0.5"
    )
    expected = at_budget(PRESETS["quick"]("gap"), 5000)
    model_config = replace(
        expected.model_config,
        residual_dynamics=False,
        dynamics_init="default",
        dynamics_init_scale=1.0,
        action_history=0,
        beta=0.5,
    )
    assert build_config(args) == replace(expected, model_config=model_config)
    assert build_config(args).model_config.residual_dynamics is False


@pytest.mark.parametrize("model", ["gap", "standard", "vae"])
@pytest.mark.parametrize("preset", ["paper", "quick", "authors", "smoke"])
def test_each_preset_without_flags_is_the_preset(model, preset):
    assert build_config(parse(f"--model {model} --preset {preset}")) == PRESETS[preset](model)


def test_every_train_config_flag_sets_its_field():
    args = parse(
        "--model standard --preset authors --iterations 600 --batch-size 8 --lr 0.01 --seed 3"
        " --device cpu --precision fp32 --horizon-every 7 --horizon-cap 4 --episodes 20"
        " --snapshot-every 5 --consistency 2 --consistency-steps 1"
        " --prediction-weight 0.5 --residual-dynamics on"
    )
    # at_budget first (authors rescales its curriculum), then the explicit --horizon-every
    expected = replace(
        at_budget(PRESETS["authors"]("standard"), 600),
        batch_size=8,
        lr=0.01,
        seed=3,
        device="cpu",
        precision="fp32",
        horizon_every=7,
        horizon_cap=4,
        episodes=20,
        snapshot_every=5,
    )
    model_config = replace(
        expected.model_config,
        consistency_weight=2.0,
        consistency_steps=1,
        prediction_weight=0.5,
        residual_dynamics=True,
    )
    assert build_config(args) == replace(expected, model_config=model_config)
    # without --horizon-every, the authors' curriculum scales with --iterations
    scaled = build_config(parse("--model gap --preset authors --iterations 600"))
    assert scaled == at_budget(PRESETS["authors"]("gap"), 600)
    assert scaled.horizon_every != PRESETS["authors"]("gap").horizon_every


def test_rig_flags_set_rig_s_config_and_its_vae_s():
    args = parse(
        "--model rig --preset smoke --steps 10 --seed 2 --device cpu --iterations 9"
        " --batch-size 5 --lr 0.1 --episodes 3"
    )
    config, vae_overrides = build_rig_config(args)
    expected = replace(RIG_PRESETS["smoke"](), steps=10, seed=2, device="cpu", vae_iterations=9)
    assert config == expected
    assert vae_overrides == {"batch_size": 5, "lr": 0.1, "episodes": 3}
    plain = build_rig_config(parse("--model rig --preset plateau"))
    assert plain == (RIG_PRESETS["plateau"](), {})


def test_the_table_names_real_fields_and_the_models_that_use_them():
    known = {
        "train": {f.name for f in fields(TrainConfig)},
        "model_config": {f.name for f in fields(ModelConfig)},
        "rig": {f.name for f in fields(RigConfig)},
        "vae": {f.name for f in fields(TrainConfig)},
    }
    for option in OPTIONS:
        for target, names in known.items():
            field = getattr(option, target)
            assert field is None or field in names, (option.flag, target, field)
        if option.train or option.model_config:
            assert set(LATENT) <= set(option.models), option.flag
        if option.rig or option.vae:
            assert "rig" in option.models, option.flag
    assert len({option.flag for option in OPTIONS}) == len(OPTIONS)


def test_every_flag_a_model_uses_is_accepted():
    for model in ["gap", "rig"]:
        args = parse(f"--model {model}")
        args.given_flags = tuple(o.flag for o in OPTIONS if model in o.models)
        refuse_flags_that_do_not_apply(args)  # no GapError
    given = parse("--model gap --nproc 1 --no-progress").given_flags
    assert given == ("--data", "--out", "--model", "--nproc", "--no-progress")


def test_a_flag_rig_does_not_use_is_refused_in_one_line(capsys, tmp_path):
    code, errors = run_main(capsys, tmp_path, "--model rig --horizon-cap 3")
    assert code == 2 and len(errors) == 1
    assert errors[0].startswith("gap train: error: --horizon-cap does not apply to rig (it uses: ")
    uses = errors[0].split("(it uses: ")[1].rstrip(")").split(", ")
    assert "--steps" in uses and "--vae" in uses and "--horizon-cap" not in uses
    code, errors = run_main(capsys, tmp_path, f"--model rig {NOT_RIG_S}")
    flags = ", ".join(word for word in NOT_RIG_S.split() if word.startswith("--"))
    assert code == 2 and len(errors) == 1
    assert errors[0].startswith(f"gap train: error: {flags} do not apply to rig (it uses: ")


@pytest.mark.parametrize("flag", ["--steps 10", "--vae X"])
@pytest.mark.parametrize("model", ["gap", "standard"])
def test_rig_s_own_flags_are_refused_for_a_latent_model(capsys, tmp_path, flag, model):
    code, errors = run_main(capsys, tmp_path, f"--model {model} {flag}")
    name = flag.split()[0]
    assert code == 2 and len(errors) == 1
    assert errors[0].startswith(f"gap train: error: {name} does not apply to {model} (it uses: ")
    assert "--nproc" in errors[0] and "--steps," not in errors[0] and "--vae," not in errors[0]


def test_a_preset_of_the_other_trainer_is_refused_in_one_line(capsys, tmp_path):
    code, errors = run_main(capsys, tmp_path, "--model gap --preset plateau")
    refusal = "gap train: error: preset 'plateau' is rig's; gap trains with paper, quick, authors"
    assert code == 2 and errors == [f"{refusal}, smoke"]
    code, errors = run_main(capsys, tmp_path, "--model rig --preset authors")
    refusal = "gap train: error: rig has no preset 'authors'; choose one of paper, quick"
    assert code == 2 and errors == [f"{refusal}, plateau, smoke"]


def test_every_flag_of_the_table_is_in_the_help(capsys):
    with pytest.raises(SystemExit) as exit:
        main(["train", "--help"])
    assert exit.value.code == 0
    text = capsys.readouterr().out
    packed = "".join(text.split())  # argparse wraps the help texts to the terminal's width
    for option in OPTIONS:
        assert f" {option.flag} " in " ".join(text.split()), option.flag
        assert "".join(option.help.split()) in packed, option.flag
