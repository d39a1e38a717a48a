"""The training configuration: sections round trip, one command line for `rlnav train` and `rlnav
trainer` generated from the fields, `--set` by dotted or bare name, YAML files beside the presets,
`--help-config`, and clear errors for what does not exist."""

import dataclasses

import pytest

from rlnav.agent import config
from rlnav.agent.config import SECTIONS, TrainConfig, preset
from rlnav.cli import build_parser


def parse(*argv, command="train"):
    return build_parser(command).parse_args([command, *argv])


@pytest.mark.parametrize("name", ["paper", "default", "walls"])
def test_presets_round_trip_through_their_plain_form(name):
    cfg = preset(name)
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown field"):
        TrainConfig.from_dict({**cfg.to_dict(), "lr": 1e-3})      # a flat field of no section


def test_train_and_trainer_take_the_same_generated_options():
    for command in ("train", "trainer"):
        args = parse("--config", "paper", "--seed", "3", "--episodes", "7", "--stop-at-target",
                     "--set", "algorithm.lr=3e-4", "--set", "dueling=true", "--set", "encoding.goal_features=true",
                     command=command)
        cfg = config.from_args(args)
        assert (cfg.seed, cfg.episodes, cfg.stop_at_target) == (3, 7, True)
        assert cfg.algorithm.lr == 3e-4 and cfg.algorithm.dueling and cfg.encoding.goal_features
        assert cfg.curriculum == preset("paper").curriculum
    # a flag wins over --set of the same field; no flag keeps the configuration's value
    assert config.from_args(parse("--seed", "4", "--set", "seed=9")).seed == 4
    assert config.from_args(parse()).episodes == preset("default").episodes


def test_set_names_a_field_once_and_refuses_what_is_not_one():
    cfg = preset("default")
    assert config.apply_overrides(cfg, ["replay.buffer_size=10"]).replay.buffer_size == 10
    assert config.apply_overrides(cfg, ["learning_starts=5"]).algorithm.learning_starts == 5
    assert config.apply_overrides(cfg, ["hidden=32,16"]).algorithm.hidden == (32, 16)
    for item, says in (("max_path_distance=2", "several sections: say encoding.max_path_distance or "
                                               "reward.max_path_distance"),
                       ("lrr=1", "unknown configuration field 'lrr'"), ("algorithm.nope=1", "unknown field"),
                       ("nope.lr=1", "unknown section 'nope'"), ("double=maybe", "expected true or false"),
                       ("lr", "expected FIELD=VALUE"), ("n_step=0", "at least 1"), ("agent=ppo", "not one of")):
        with pytest.raises(ValueError, match=says):
            config.apply_overrides(cfg, [item])
    names = [f.name for part in SECTIONS.values() for f in dataclasses.fields(part)]
    owned = [n for n in names if names.count(n) > 1]
    assert set(owned) == {"max_path_distance"}        # the encoding's clip and the reward's end


def test_a_stage_is_a_comma_list_and_stages_are_separated_by_spaces():
    cfg = config.apply_overrides(preset("paper"), ["curriculum.stages=train_near,train_cross train_stage2"])
    assert cfg.curriculum.stages == ("train_near,train_cross", "train_stage2")
    assert preset("default").curriculum.stages == (config.MIXED_STAGE,) and "," in config.MIXED_STAGE
    assert preset("walls").curriculum.stages == (config.WALLS_STAGE,)
    assert preset("walls").evaluation.stage == config.WALLS_VALIDATION and ":val" in config.WALLS_VALIDATION


def test_a_yaml_file_is_a_configuration(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("base: default\nseed: 2\nalgorithm: {lr: 0.0003, n_step: 5}\ncurriculum:\n  stages: [train_stage2]\n")
    cfg = config.from_args(parse("--config", str(f), "--set", "evaluation.eval_every=10"))
    assert (cfg.seed, cfg.algorithm.lr, cfg.algorithm.n_step, cfg.curriculum.stages) == (2, 3e-4, 5, ("train_stage2",))
    assert cfg.algorithm.double and cfg.actions == "fine" and cfg.evaluation.eval_every == 10   # the rest: default's
    assert config.load(str(f)).replace(**{"evaluation.eval_every": 10}) == cfg
    f.write_text("algorithm: {learning_rate: 0.1}\n")
    with pytest.raises(ValueError, match=r"mine.yaml: algorithm: unknown field\(s\) \['learning_rate'\]"):
        config.load(str(f))
    f.write_text("algorithm: {lr: fast}\n")
    with pytest.raises(ValueError, match="mine.yaml: algorithm: lr: expected float, got 'fast'"):
        config.load(str(f))
    with pytest.raises(ValueError, match="known: paper, default, walls, or a .yaml file"):
        config.load("nosuch")


def test_qlearning_trains_on_the_quantised_state_whatever_the_preset():
    assert not preset("default").encoding.quantise
    assert preset("default", "qlearning").encoding.quantise


def test_help_config_lists_every_field_with_its_doc_and_value(capsys):
    assert config.from_command_line(parse("--help-config", "--config", "paper"), "rlnav train") == 0
    out = capsys.readouterr().out
    for part, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            assert f"{part}.{f.name} " in out
    assert "algorithm.lr" in out and "Adam learning rate" in out and "[paper: 0.001]" in out
    assert config.from_command_line(parse("--set", "lr=x"), "rlnav train") == 2
    assert "rlnav train: lr: could not convert" in capsys.readouterr().err


@pytest.mark.parametrize("field, stage", [("curriculum.stages", "rooms:train corridor:test"),
                                          ("evaluation.stage", "rooms:val,barn_mapped:test")])
def test_a_configuration_never_trains_or_chooses_on_test_worlds(field, stage):
    with pytest.raises(ValueError, match=f"{field}: .*:test is test data"):
        config.apply_overrides(preset("walls"), [f"{field}={stage}"])

