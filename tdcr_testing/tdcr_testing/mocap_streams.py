"""An analytic tip trajectory and 120 Hz mocap streams of it, for the bridge's tests and benchmark.

The trajectory is given in tdcr_base; `to_mocap` maps it into the mocap world frame with the inverse
of a ResamplerConfig's transforms, written independently of the resampler's forward mapping.
"""

import numpy as np
from scipy.spatial.transform import Rotation

CIRCLE_RADIUS = 0.05  # [m]
CIRCLE_PERIOD = 4.0  # [s]: about 79 mm/s, faster than the paper's trajectories
CENTER = np.array([0.01, -0.02, 0.70])  # [m]


def tip_pose(t):
    """True tip pose at times t [s] (array): positions (n, 3) [m] and Rotation (n,) in tdcr_base."""
    t = np.atleast_1d(np.asarray(t, float))
    w = 2.0 * np.pi / CIRCLE_PERIOD
    positions = CENTER + np.stack([CIRCLE_RADIUS * np.cos(w * t), CIRCLE_RADIUS * np.sin(w * t),
                                   0.01 * np.sin(2 * w * t)], axis=1)
    rotvecs = np.stack([0.3 * np.sin(w * t), 0.2 * np.cos(w * t), 0.5 * np.sin(0.5 * w * t)], axis=1)
    return positions, Rotation.from_rotvec(rotvecs)


def to_mocap(config, positions, rotations):
    """Rigid-body pose in the mocap world frame whose tip (in tdcr_base) is (positions, rotations)."""
    base_from_mocap = Rotation.from_quat(config.mocap_to_base_rotation)
    tip_in_body = Rotation.from_quat(config.body_to_tip_rotation)
    body_in_base = rotations * tip_in_body.inv()
    body_position_base = positions - body_in_base.apply(config.body_to_tip_translation)
    mocap_from_base = base_from_mocap.inv()
    body_position = mocap_from_base.apply(body_position_base - config.mocap_to_base_translation)
    return body_position, (mocap_from_base * body_in_base).as_quat()


def mocap_stream(config, duration, rate=120.0, jitter=0.001, position_noise=0.0, rotation_noise=0.0,
                 start=0.0, seed=0):
    """Samples of the trajectory as a mocap system delivers them: (stamps (n,), p (n, 3), quat (n, 4)).

    Stamps are the nominal frame times plus uniform jitter in [-jitter, jitter]; each pose is the true
    one at its stamp plus Gaussian noise (per-axis position std [m], per-axis rotation-vector std [rad]).
    """
    rng = np.random.default_rng(seed)
    count = int(round(duration * rate))
    stamps = start + np.arange(count) / rate + rng.uniform(-jitter, jitter, count)
    positions, rotations = tip_pose(stamps)
    positions = positions + rng.normal(0.0, position_noise, positions.shape)
    rotations = rotations * Rotation.from_rotvec(rng.normal(0.0, rotation_noise, (count, 3)))
    body_positions, quats = to_mocap(config, positions, rotations)
    return stamps, body_positions, quats


def replay(resampler, stamps, positions, quats, ticks):
    """Feed samples and ticks in time order, as they would arrive; returns {tick: TickAnswer}.

    A sample arrives at its stamp, a tick at its time; pending ticks are resolved after every event
    with `now` = that event's time, and at the end with `now` far past the last tick.
    """
    events = [(stamp, 1, index) for index, stamp in enumerate(stamps)] + [(tick, 0, None) for tick in ticks]
    answers = {}
    for time, kind, index in sorted(events):
        if kind:
            resampler.add_sample(stamps[index], positions[index], quats[index])
        else:
            resampler.add_tick(time)
        answers.update((a.tick, a) for a in resampler.resolve(now=time))
    answers.update((a.tick, a) for a in resampler.resolve(now=max(ticks) + 10.0))
    return answers


def errors(answers):
    """Position [m] and rotation [rad] errors of the answered ticks against the true trajectory."""
    answered = sorted(t for t, a in answers.items() if a.pose is not None)
    true_positions, true_rotations = tip_pose(answered)
    positions = np.array([answers[t].pose.p for t in answered])
    rotations = Rotation.from_rotvec([answers[t].pose.rotvec for t in answered])
    return (np.linalg.norm(positions - true_positions, axis=1),
            (true_rotations.inv() * rotations).magnitude())
