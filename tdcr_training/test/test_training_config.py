"""The training configs: one schema for both commands, every bad value refused naming its source."""

from pathlib import Path

import pytest

from tdcr_training import train_dynamics, train_policy, training_config, training_loop
from tdcr_training.training_config import ConfigError

BAD_DYNAMICS = [  # (override, field named in the error)
    ("train.batch_size=true", "train.batch_size must be an integer >= 1"),
    ("train.batch_size=2.5", "train.batch_size must be an integer"),
    ("train.windows_per_epoch=-5", "train.windows_per_epoch must be an integer >= 1 or null"),
    ("train.n_warmup=0", "train.n_warmup must be an integer >= 1"),
    ("train.loss_weights.p=-1", "train.loss_weights.p must be a number >= 0"),
    ("train.loss_weights={l: 0, v: 0, p: 0, phi: 0}", "train.loss_weights must be a mapping"),
    ("train.lr=.inf", "train.lr must be a number > 0"),
    ("train.lr=.nan", "train.lr must be a number > 0"),
    ("train.lr=0", "train.lr must be a number > 0"),
    ("model.dropout=1.0", r"model.dropout must be a number in \[0, 1\)"),
    ("model.variant=Transformer", "model.variant must be one of"),
    ("data.val_split=validation", "data.val_split must be one of"),
    ("train.learning_rate=1", "unknown config key 'train.learning_rate'"),
]
BAD_POLICY = [
    ("train.n_warmup=-5", "train.n_warmup must be an integer >= 1 or null"),
    ("loss.position_tolerance=0", "loss.position_tolerance must be a number > 0"),
    ("loss.discount=0", r"loss.discount must be a number in \(0, 1\]"),
    ("train.batches_per_epoch=0", "train.batches_per_epoch must be an integer >= 1"),
    ("train.reference_mix.library=-0.1", "train.reference_mix.library must be a number >= 0"),
    ("train.constraint_mode=none", "train.constraint_mode must be one of"),
    ("shift.jump_rate=2", r"shift.jump_rate must be a number in \[0, 1\]"),
    ("policy.hidden_input=first", "policy.hidden_input must be one of"),
]


@pytest.mark.parametrize("override, message", BAD_DYNAMICS)
def test_bad_dynamics_values_are_refused_naming_the_override(override, message):
    with pytest.raises(ConfigError, match=f"^override '{override[:12]}.*{message}"):
        train_dynamics.load_config("cpu", [override])


@pytest.mark.parametrize("override, message", BAD_POLICY)
def test_bad_policy_values_are_refused_naming_the_override(override, message):
    with pytest.raises(ConfigError, match=f"^override '{override[:12]}.*{message}"):
        train_policy.load_config("cpu", [override])


def test_a_bad_value_in_a_file_names_the_file(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text(training_config.config_path("tdcr_training", "policy_cpu.yaml").read_text()
                     .replace("n_warmup: null", "n_warmup: -5"))
    with pytest.raises(ConfigError, match=f"^{path}: train.n_warmup must be an integer >= 1 or null, got -5"):
        train_policy.load_config(str(path))
    # an override that corrects the file's value is what counts
    assert train_policy.load_config(str(path), ["train.n_warmup=3"])["train"]["n_warmup"] == 3
    path.write_text("train: [1, 2]\n")
    with pytest.raises(ConfigError, match=f"^{path}: config section 'train' must be a mapping"):
        train_policy.load_config(str(path))
    path.write_text("train: {epochs: 3\n")
    with pytest.raises(ConfigError, match=f"^{path}: not a readable YAML file"):
        train_policy.load_config(str(path))


def test_missing_keys_take_the_schema_defaults_and_values_are_normalised(tmp_path):
    path = tmp_path / "short.yaml"
    path.write_text("train:\n  epochs: 3\n  lr: 1e-3\n")  # YAML 1.1 reads 1e-3 as a string
    config = train_dynamics.load_config(str(path))
    assert config["train"]["epochs"] == 3 and config["train"]["lr"] == 1e-3
    assert config["model"] == {"variant": "MultiResGRU", "hidden": 1024, "layers": 3, "dropout": 0.3}
    assert config["train"]["loss_weights"]["phi"] == 12.0
    # a mapping's entries: one left out takes its default, an unknown one is refused
    policy = train_policy.load_config("cpu", ["train.reference_mix={recorded: 1.0}"])
    assert policy["train"]["reference_mix"] == {"recorded": 1.0, "measured": 0.4, "library": 0.2, "held": 0.0}
    with pytest.raises(ConfigError, match="train.reference_mix must be a mapping"):
        train_policy.load_config("cpu", ["train.reference_mix={recorded: 1.0, replayed: 1.0}"])


def test_the_learning_rate_is_constant_or_a_cosine_from_lr_to_a_tenth():
    constant = {"lr": 1e-3, "epochs": 5, "lr_decay": "none"}
    assert [training_loop.epoch_lr(constant, e) for e in range(1, 6)] == [1e-3] * 5
    cosine = {**constant, "lr_decay": "cosine"}
    rates = [training_loop.epoch_lr(cosine, e) for e in range(1, 6)]
    assert rates[0] == pytest.approx(1e-3) and rates[2] == pytest.approx(5.5e-4) and rates[-1] == pytest.approx(1e-4)
    assert all(a > b for a, b in zip(rates, rates[1:]))


def test_a_checkpoint_that_predates_a_key_resumes_with_its_default():
    config = train_policy.load_config("cpu", ["train.lr_decay=none"])  # the key's default
    older = {section: dict(values) for section, values in config.items()}
    del older["train"]["lr_decay"]
    normalize = lambda saved: training_config.check(saved, training_config.POLICY)  # noqa: E731
    training_loop.check_resumable(config, normalize(older))
    changed = train_policy.load_config("cpu", ["train.lr_decay=cosine"])
    with pytest.raises(ValueError, match=r"differs from the checkpoint in \['train.lr_decay'\]"):
        training_loop.check_resumable(changed, normalize(older))


@pytest.mark.parametrize("command, argv", [
    (train_dynamics, ["train.batch_size=true"]),
    (train_policy, ["--model", "nowhere", "train.n_warmup=-5"]),
])
def test_the_commands_print_one_line_and_exit_non_zero(command, argv, tmp_path, capsys):
    argv = ["--out", str(tmp_path / "run"), *argv[:-1], "data.path=nowhere", argv[-1]]
    assert command.main(argv) == 1
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert f"override '{argv[-1]}'" in err and argv[-1].split("=")[0] in err
    assert not (tmp_path / "run").exists()  # refused before any work


def test_every_field_has_a_description_and_the_presets_fit_the_schema():
    for schema in (training_config.DYNAMICS, training_config.POLICY):
        assert all(spec.limits.description for spec in training_config.specs(schema))
    for name in ("cpu", "paper"):
        train_dynamics.load_config(name)
        train_policy.load_config(name)
    table = training_config.markdown(training_config.POLICY)
    assert "| `train.n_warmup` | int or null | null | >= 1 |" in table


def test_the_docs_hold_the_current_schema():
    docs = Path(__file__).resolve().parents[2] / "docs"
    assert training_config.markdown(training_config.DYNAMICS) in (docs / "dynamics.md").read_text()
    assert training_config.markdown(training_config.POLICY) in (docs / "neural_policy.md").read_text()
