"""reproduce: Table I's subsets get as many updates as train (the paper's 200-epoch rule); the
study plan: seeds, parameter-matched cells; the summary of a run that trained no dynamics model."""

from tdcr_training.models import DynamicsModel
from tdcr_training.reproduce import SUBSETS, VARIANTS, dynamics_from_elsewhere, study_plan, subset_epochs
from tdcr_training.train_dynamics import load_config


def test_full_pass_epochs_grow_as_the_subset_shrinks():
    # paper preset: an epoch is a full pass, so half the steps need twice the epochs
    assert load_config("paper")["train"]["windows_per_epoch"] is None
    assert subset_epochs("paper", None, 700_000, 350_000) == 2 * load_config("paper")["train"]["epochs"]
    assert subset_epochs("paper", 30, 900, 300) == 90
    assert subset_epochs("paper", 30, 900, 900) == 30


def test_fixed_windows_per_epoch_keep_the_epochs():
    # cpu preset: a fixed number of windows per epoch gives every split the same updates per epoch
    assert load_config("cpu")["train"]["windows_per_epoch"]
    assert subset_epochs("cpu", None, 700_000, 350_000) == load_config("cpu")["train"]["epochs"]
    assert subset_epochs("cpu", 7, 700_000, 100_000) == 7


def test_the_study_trains_every_configuration_with_each_seed_at_the_gru_s_parameter_count():
    config = load_config("cpu")
    width, layers, n_warmup = config["model"]["hidden"], config["model"]["layers"], config["train"]["n_warmup"]
    plan = study_plan("cpu", seeds=3)
    assert len(plan) == 3 * (len(VARIANTS) + len(SUBSETS)) and len({run["name"] for run in plan}) == len(plan)
    assert {(run["variant"], run["split"]) for run in plan if run["split"] != "train"} == {
        ("MultiResGRU", subset) for subset in SUBSETS}
    gru = DynamicsModel("MultiResGRU", width, layers, 0.0, n_warmup).describe()["parameters"]
    for run in plan:
        assert run["seed"] in (0, 1, 2)
        counted = DynamicsModel(run["variant"], run["hidden"] or width, layers, 0.0, n_warmup).describe()["parameters"]
        assert abs(counted - gru) / gru < 0.02, run
    assert {run["variant"] for run in plan if run["hidden"]} == {"MultiResLSTM", "MultiResRNN", "ResMLP"}
    assert [run["split"] for run in study_plan("cpu", seeds=1, ablations=False)] == ["train", *SUBSETS]
    assert {run["variant"] for run in study_plan("cpu", seeds=1, table_i=False)} == set(VARIANTS)


def test_a_run_without_its_own_dynamics_training_names_the_model_it_came_with():
    from tdcr_core.artifacts import ModelMetadata
    from tdcr_core.resources import shipped_model_dir

    dynamics = ModelMetadata.read(shipped_model_dir()).dynamics
    sentence = dynamics_from_elsewhere(shipped_model_dir())
    assert dynamics.sha256[:12] in sentence and f"{int(dynamics.training_data['steps']):,} steps" in sentence
