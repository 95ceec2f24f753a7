"""The simulated-robot backend: plant stepped per tick, mocap frames, enable semantics."""

import numpy as np
import pytest

from tdcr_core.observation import DT
from tdcr_driver.backends import BackendError, SimBackend

pytestmark = pytest.mark.timeout(120)

U = np.array([5.0, -2.5, -2.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]) * 1e-3


def run(backend, u, ticks):
    frames = []
    for _ in range(ticks):
        backend.write_velocity(u)
        backend.step(DT)
        frames += backend.take_mocap_samples()
    return backend.read_state(), frames


@pytest.fixture(scope="module")
def backend():
    sim = SimBackend(seed=1)
    sim.connect()
    yield sim
    sim.close()


def test_disabled_motors_hold_still(backend):
    (l0, _), _ = run(backend, np.zeros(9), 1)
    (l1, v1), _ = run(backend, U, 25)
    assert np.abs(l1 - l0).max() < 2e-5 and np.abs(v1).max() < 5e-4


def test_enabled_motors_follow_and_mocap_streams(backend):
    backend.enable()
    (l0, _), _ = run(backend, np.zeros(9), 1)
    start = backend.plant.time
    (l1, v1), frames = run(backend, U, 50)  # 1 s
    assert l1[0] - l0[0] > 3e-3 and l1[1] - l0[1] < -1.5e-3
    assert v1[0] == pytest.approx(U[0], abs=1.5e-3)
    stamps = np.array([f.stamp for f in frames])
    assert 100 <= len(frames) <= 121  # 120 Hz, minus dropouts and gaps
    assert np.all(np.diff(stamps) > 0) and start < stamps[0] and stamps[-1] <= backend.plant.time
    assert all(np.isclose(np.linalg.norm(f.quaternion), 1.0) for f in frames)
    backend.disable()
    run(backend, U, 15)  # motor lag settles
    (l2, v2), _ = run(backend, U, 25)
    (l3, _), _ = run(backend, U, 25)
    assert np.abs(l3 - l2).max() < 2e-5 and np.abs(v2).max() < 5e-4


def test_frames_in_flight_come_before_the_step_and_the_step_calls_between_its_substeps():
    """As the driver ticks: the frames in flight at a tick arrive in the coming period, before every
    frame the step measures, and the plant calls back between its physics steps."""
    split, plain = SimBackend(seed=3), SimBackend(seed=3)
    for sim in (split, plain):
        sim.connect()
        sim.enable()
    calls, taken, every = [], [], []
    for _ in range(50):
        tick = split.plant.time
        in_flight = split.take_mocap_in_flight()
        assert all(tick < f.stamp <= tick + DT for f in in_flight)
        split.write_velocity(U)
        split.step(DT, lambda: calls.append(split.plant.data.time))
        measured = split.take_mocap_samples()
        assert all(f.stamp > g.stamp for f in measured for g in in_flight)
        taken += in_flight + measured
        plain.write_velocity(U)
        plain.step(DT)
        every += plain.take_mocap_samples()
    assert [f.stamp for f in taken] == [f.stamp for f in every]
    assert len(calls) == 50 * (split.plant.config.substeps - 1) and np.all(np.diff(calls) > 0)
    np.testing.assert_array_equal(split.read_state()[0], plain.read_state()[0])


def test_wrong_step_and_bad_velocity_are_backend_errors(backend):
    with pytest.raises(BackendError, match="steps"):
        backend.step(0.01)
    with pytest.raises(BackendError, match="finite"):
        backend.write_velocity([np.nan] * 9)
    with pytest.raises(BackendError):
        backend.write_velocity(np.zeros(8))


def test_mocap_off():
    sim = SimBackend(mocap=False)
    sim.connect()
    sim.step(DT)
    assert sim.mocap is None and sim.take_mocap_samples() == []
    sim.close()
    with pytest.raises(BackendError):
        sim.read_state()
