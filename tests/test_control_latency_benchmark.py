"""The control-step benchmark runs on random weights (it prints figures; this checks it runs at all)."""

import numpy as np

from benchmarks.control_latency import build_model_dir, step_latency


def test_step_latency_runs_on_random_weights(tmp_path):
    n_dynamics, n_policy = build_model_dir("cpu", tmp_path)
    times, cpu = step_latency(tmp_path, 20)
    assert n_dynamics > 0 and n_policy > 0
    assert times.shape == cpu.shape == (20,)
    assert np.all(times > 0) and np.all(cpu >= 0)
