"""The mocap timing floor (benchmarks/mocap_timing_floor.py): the replay's decisions follow the
simulated mocap's statistics."""

import numpy as np

from benchmarks.mocap_timing_floor import figures, replay, table
from tdcr_core.observation import DT
from tdcr_sim.plant import PlantConfig

PERIOD = 1.0 / float(PlantConfig.load()["mocap"]["rate"])  # [s] the simulated mocap's frame period
CLEAN = {"mocap": {"dropout_probability": 0.0, "gap_probability": 0.0}}


def test_a_mocap_that_loses_no_frame_decides_every_tick_within_a_period_plus_jitter():
    replayed = replay(0.5, seed=0, plant_config=PlantConfig.load().replace(CLEAN))
    result = figures(*replayed)
    assert result["ticks"] == len(replayed[1]) == 1500
    assert not replayed[2][1:].any()  # tick 0 has no frame before it
    assert np.all(np.isfinite(replayed[1])) and np.all(replayed[1] >= 0.0)
    assert replayed[1].max() < PERIOD + 0.005  # one period plus five sigma of the latency jitter
    assert all(share == 0.0 for share, _ in result["misses"].values())


def test_tracking_gaps_leave_ticks_undecided_past_the_next_tick():
    gappy = PlantConfig.load().replace({"mocap": {"dropout_probability": 0.0, "gap_probability": 0.01}})
    replayed = replay(0.5, seed=0, plant_config=gappy)
    result = figures(*replayed)
    assert result["lost"] > 0.0
    share, without_lost = result["misses"][0.0]
    assert share > 0.0 and without_lost == 0.0  # only ticks that lost their first frame miss
    assert np.nanmax(replayed[1]) > DT
    assert result["misses"][0.005][0] >= share  # a larger budget never misses less


def test_the_doc_table_has_a_row_per_seed_with_the_floors():
    gappy = PlantConfig.load().replace({"mocap": {"dropout_probability": 0.0, "gap_probability": 0.01}})
    results = {seed: figures(*replay(0.2, seed=seed, plant_config=gappy)) for seed in (3, 7)}
    lines = table(results, 0.2, "docs/faults.md").splitlines()
    assert len(lines[0].split("|")) == len(lines[1].split("|")) == len(lines[2].split("|")) == 11
    share = 100 * results[7]["misses"][0.0][0]
    assert lines[3].startswith("| 7 | 600 |") and f"| {share:.3f} % |" in lines[3]
    assert lines[-1].startswith("`python -m benchmarks.mocap_timing_floor --minutes 0.2 --seeds 3 7 "
                                "--doc docs/faults.md`")
