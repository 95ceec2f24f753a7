"""Episodes for the training tests: a small linear system and the MuJoCo plant."""

import numpy as np

from tdcr_core.constraint import apply_constraint
from tdcr_core.observation import DT, LENGTHS, TIP_POSE, U_MAX
from tdcr_training.episode import Episode


def smooth_commands(rng, steps, scale=0.5, cutoff_hz=1.0):
    """Low-pass filtered Gaussian commands within the constraint (zero section sums, |u| <= u_max)."""
    alpha = 1.0 - np.exp(-2.0 * np.pi * cutoff_hz * DT)
    raw = np.zeros(9)
    out = np.empty((steps, 9))
    for t in range(steps):
        raw += alpha * (rng.normal(0.0, scale * U_MAX * 3.0, 9) - raw)
        out[t] = apply_constraint(raw)
    return out


def linear_episodes(count=4, steps=300, seed=0):
    """A first-order motor lag, integrating lengths and a linear length -> tip pose map."""
    rng = np.random.default_rng(seed)
    to_position = rng.normal(0.0, 2.0, (3, 9))
    to_rotation = rng.normal(0.0, 20.0, (3, 9))
    episodes = []
    for k in range(count):
        u = smooth_commands(rng, steps)
        lengths = np.zeros(9)
        velocity = np.zeros(9)
        obs = np.empty((steps, 24))
        for t in range(steps):
            obs[t] = np.concatenate([lengths, velocity, [0.0, 0.0, 0.768] + to_position @ lengths,
                                     to_rotation @ lengths])
            velocity = velocity + (u[t] - velocity) * DT / 0.05
            lengths = lengths + velocity * DT
        ref = np.vstack([obs[1:, TIP_POSE], obs[-1:, TIP_POSE]])
        episodes.append(Episode(obs, u, ref, {"name": f"linear-{seed}-{k}", "source": "linear"}))
    return episodes


def plant_episodes(count=3, steps=400, seed=0):
    """Random smooth constrained commands on the MuJoCo plant; ref holds the next measured pose."""
    from tdcr_sim.plant import PlantConfig, TDCRPlant

    rng = np.random.default_rng(seed)
    episodes = []
    for k in range(count):
        plant = TDCRPlant(PlantConfig.load(), seed=seed + k)
        commands = smooth_commands(rng, steps, scale=0.4, cutoff_hz=0.5)
        obs = [plant.reset()]
        sent = []
        for t in range(steps - 1):
            # pull the lengths back towards zero so the random walk stays in the workspace
            u = apply_constraint(commands[t] - 2.0 * obs[-1][LENGTHS])
            sent.append(u)
            obs.append(plant.step(u))
        sent.append(np.zeros(9))
        obs = np.array(obs)
        ref = np.vstack([obs[1:, TIP_POSE], obs[-1:, TIP_POSE]])
        episodes.append(Episode(obs, np.array(sent), ref, {"name": f"plant-{seed}-{k}", "source": "plant"}))
    return episodes
