"""reproduce: Table I's subsets get as many updates as train (the paper's 200-epoch rule)."""

from tdcr_training.reproduce import subset_epochs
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
