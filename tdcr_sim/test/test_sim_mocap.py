"""Simulated motion capture: rate, noise, latency, dropouts and the world transform."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from tdcr_core.observation import DT
from tdcr_sim.plant import PlantConfig
from tdcr_sim.sim_mocap import IN_ORDER_SPACING, MocapSample, ReleaseClock, SimulatedMocap, _slerp


def moving_tip(duration, substeps=10):
    """Tip samples like TDCRPlant.tip_samples(), one batch per control step: a known motion."""
    for k in range(int(round(duration / DT))):
        times = (k + np.arange(1, substeps + 1) / substeps) * DT
        positions = np.column_stack([0.05 * np.sin(times), 0.02 * times, 0.76 + 0 * times])
        quats = Rotation.from_rotvec(np.column_stack([0.2 * np.sin(times), 0 * times, 0.1 * times])).as_quat()
        yield times, positions, quats


def truth(times):
    positions = np.column_stack([0.05 * np.sin(times), 0.02 * times, 0.76 + 0 * times])
    return positions, Rotation.from_rotvec(np.column_stack([0.2 * np.sin(times), 0 * times, 0.1 * times]))


def collect(mocap, duration):
    frames = []
    for batch in moving_tip(duration):
        arrived = mocap.update(*batch)
        assert all(f.stamp <= batch[0][-1] + 1e-12 for f in arrived)
        frames += arrived
    return frames


@pytest.fixture(scope="module")
def config():
    return PlantConfig.load()


def test_rate_noise_and_latency(config):
    clean = config.replace({"mocap": {"dropout_probability": 0.0, "gap_probability": 0.0}})
    frames = collect(SimulatedMocap(clean, seed=1), 20.0)
    stamps = np.array([f.stamp for f in frames])
    assert len(frames) == pytest.approx(20.0 * 120, abs=2)
    assert np.all(np.diff(stamps) > 0)
    params = clean["mocap"]
    # Exposure = the 120 Hz grid; the delay is the stamp minus the grid time just before it.
    phase = np.median(np.mod(stamps - params["latency"], 1 / 120))
    exposures = np.round((stamps - params["latency"] - phase) * 120) / 120 + phase
    delay = stamps - exposures
    assert np.mean(delay) == pytest.approx(params["latency"], abs=3e-4)
    true_p, true_r = truth(exposures)
    error = np.array([f.position for f in frames]) - true_p
    assert np.std(error) == pytest.approx(params["position_noise_std"], rel=0.1)
    assert abs(np.mean(error)) < 2e-5
    angle = (Rotation.from_quat([f.quaternion for f in frames]) * true_r.inv()).magnitude()
    expected = np.deg2rad(params["rotation_noise_std_deg"]) * np.sqrt(8 / np.pi)  # mean of a chi(3)
    assert np.mean(angle) == pytest.approx(expected, rel=0.1)


def test_dropouts_and_gaps(config):
    gappy = config.replace({"mocap": {"dropout_probability": 0.05, "gap_probability": 0.01,
                                      "gap_duration": [0.05, 0.1], "latency_jitter": 0.0}})
    stamps = np.array([f.stamp for f in collect(SimulatedMocap(gappy, seed=2), 20.0)])
    intervals = np.diff(stamps) * 120
    assert 0.8 * 2400 < len(stamps) < 0.97 * 2400
    assert np.sum(np.round(intervals) == 2) > 20  # single missing frames
    assert np.sum(intervals >= 6) > 3  # short gaps of 50-100 ms


def test_world_transform(config):
    rotation = Rotation.from_euler("z", 90, degrees=True)
    moved = config.replace({"mocap": {"world_from_base_translation": [1.0, 2.0, 0.5],
                                      "world_from_base_quaternion": rotation.as_quat().tolist(),
                                      "position_noise_std": 0.0, "rotation_noise_std_deg": 0.0,
                                      "dropout_probability": 0.0, "gap_probability": 0.0}})
    mocap = SimulatedMocap(moved, seed=0)
    frame = collect(mocap, 0.2)[-1]
    p_world, q_world = mocap.base_to_world(np.array([[0.1, 0.0, 0.7]]), np.array([[0.0, 0.0, 0.0, 1.0]]))
    np.testing.assert_allclose(p_world[0], [1.0, 2.1, 1.2], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(q_world[0]).as_quat(canonical=True),
                               rotation.as_quat(canonical=True), atol=1e-12)
    assert frame.position[0] == pytest.approx(1.0 - 0.02 * (frame.stamp - 0.004), abs=2e-5)


def test_deterministic_and_new_session(config):
    a, b = SimulatedMocap(config, seed=5), SimulatedMocap(config, seed=5)
    fa, fb = collect(a, 1.0), collect(b, 1.0)
    assert [f.stamp for f in fa] == [f.stamp for f in fb]
    np.testing.assert_array_equal(np.array([f.position for f in fa]), np.array([f.position for f in fb]))
    again = collect(a, 1.0)  # times restart at 0: the plant was reset
    assert len(again) > 100 and again[0].stamp < 0.05


def test_bad_config_and_input(config):
    with pytest.raises(ValueError):
        SimulatedMocap(config.replace({"mocap": {"rate": 0.0}}))
    with pytest.raises(ValueError):
        SimulatedMocap(config.replace({"mocap": {"dropout_probability": 1.5}}))
    with pytest.raises(ValueError):
        SimulatedMocap(config).update(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)))


def schedule(frames, plant_time, tick_start, tick_ns, last_stamp_ns=0):
    clock = ReleaseClock()
    clock.last_stamp_ns = last_stamp_ns
    clock.start_tick(plant_time, tick_start, tick_ns)
    return clock.schedule(frames)


def test_release_clock_releases_each_frame_at_its_arrival_with_increasing_stamps():
    frames = [MocapSample(10.004, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])),
              MocapSample(10.0123, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))]
    tick_ns = 1_700_000_000_000_000_000
    on_time = schedule(frames, 10.0, 500.0, tick_ns)
    assert [round((release - 500.0) * 1e4) for release, _, _ in on_time] == [40, 123]
    assert [stamp - tick_ns for _, stamp, _ in on_time] == [4_000_000, 12_300_000]
    assert [frame for _, _, frame in on_time] == frames
    # The previous frame (stamped 5 ms after this tick) arrived before this tick's plant time:
    # plant_time is stamped no earlier than it, and the frames keep their 8.3 ms spacing.
    later = schedule(frames, 10.0, 500.0, tick_ns, last_stamp_ns=tick_ns + 5_000_000)
    assert [stamp - tick_ns for _, stamp, _ in later] == [9_000_000, 17_300_000]
    assert [release for release, _, _ in later] == [release for release, _, _ in on_time]
    at_tick = schedule([MocapSample(10.0, np.zeros(3), frames[0].quaternion)], 10.0, 500.0, tick_ns,
                       last_stamp_ns=tick_ns)
    assert at_tick[0][1] == tick_ns + round(IN_ORDER_SPACING * 1e9)


def test_frames_of_a_tick_scheduled_in_parts_get_the_stamps_of_one_schedule():
    """The driver schedules a tick's frames in flight before the plant step and the rest after it:
    the second part is stamped from the same anchor, not from the first part's last stamp."""
    frames = [MocapSample(10.0 + a, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])) for a in (0.001, 0.0093, 0.0176)]
    tick_ns = 1_700_000_000_000_000_000
    whole = schedule(frames, 10.0, 500.0, tick_ns, last_stamp_ns=tick_ns - 3_000_000)
    clock = ReleaseClock()
    clock.last_stamp_ns = tick_ns - 3_000_000
    clock.start_tick(10.0, 500.0, tick_ns)
    parts = clock.schedule(frames[:1]) + clock.schedule(frames[1:])
    assert parts == whole
    assert [stamp - tick_ns for _, stamp, _ in parts] == [1_000_000, 9_300_000, 17_600_000]


def test_frames_stay_apart_as_the_bridge_reads_their_stamps_when_ticks_jitter(config):
    """A late tick followed by one on time maps plant time to stamps less than DT apart: no two
    frames may come out closer than a stream delivers them, in ns and as float seconds. Each
    tick's frames come in two parts, those in flight at the tick and those its step measures,
    as the driver takes them."""
    mocap = SimulatedMocap(config, seed=4)
    clock = ReleaseClock()
    rng = np.random.default_rng(4)
    epoch_ns, stamps, spacing = 1_797_000_000 * 10**9, [], []
    for k, batch in enumerate(moving_tip(20.0)):
        in_flight = mocap.take_in_flight(k * DT + DT)
        frames = in_flight + mocap.update(*batch)
        assert all(k * DT < f.stamp <= k * DT + DT for f in frames), "every frame arrives in its period"
        tick_ns = epoch_ns + k * 20_000_000 + int(rng.choice([0, 0, 0, 9_000_000]) + rng.integers(0, 50_000))
        clock.start_tick(k * DT, 0.0, tick_ns)
        scheduled = clock.schedule(in_flight) + clock.schedule(frames[len(in_flight):])
        if scheduled:
            batch_ns = [stamp for _, stamp, _ in scheduled]
            stamps += batch_ns
            spacing.append(np.diff(batch_ns) - np.round(np.diff([f.stamp for f in frames]) * 1e9))
    stamps = np.array(stamps)
    assert len(stamps) > 2000 and np.diff(stamps).min() >= round(IN_ORDER_SPACING * 1e9)
    seconds = stamps // 10**9 + (stamps % 10**9) * 1e-9  # as the bridge converts a stamp
    assert np.all(np.diff(seconds) > 0)
    assert np.abs(np.concatenate(spacing)).max() <= 1, "a tick keeps its frames' spacing"


def test_frames_in_flight_come_out_once_and_in_order(config):
    """take_in_flight hands out the frames measured so far that arrive by a time; update then
    returns the others: together every frame, once, in arrival order."""
    plain, split = SimulatedMocap(config, seed=7), SimulatedMocap(config, seed=7)
    every, both, in_flight_count = [], [], 0
    for k, batch in enumerate(moving_tip(5.0)):
        every += plain.update(*batch)
        taken = split.take_in_flight(k * DT + DT)
        in_flight_count += len(taken)
        both += taken + split.update(*batch)
    assert [f.stamp for f in both] == [f.stamp for f in every]
    assert all(np.array_equal(a.position, b.position) for a, b in zip(both, every))
    # Those exposed in the last 4 ms (the latency) of a 20 ms period: about a fifth.
    assert 0.1 * len(every) < in_flight_count < 0.3 * len(every)


def test_rotations_between_substeps_are_scipys_slerp():
    times = np.linspace(1.0, 1.02, 9)
    quats = Rotation.from_rotvec(np.random.default_rng(5).normal(0.0, 1.0, (9, 3))).as_quat()
    quats[::2] *= -1
    at = np.concatenate([times, np.random.default_rng(6).uniform(times[0], times[-1], 20)])
    expected = Slerp(times, Rotation.from_quat(quats))(at).as_quat()
    np.testing.assert_allclose(_slerp(times, quats, at), expected, atol=1e-12)
    np.testing.assert_allclose(_slerp(times[:1], quats[:1], times[:1]), quats[:1], atol=1e-12)
