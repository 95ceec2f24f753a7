"""Dynamics training throughput (windows/s) and where a training step spends its time.

    python benchmarks/dynamics_throughput.py [--presets cpu paper] [--iterations 5] [--device cpu]
        [--paper-batch 8] [--threads 1] [section.key=value ...]

Each iteration is one training step exactly as train_dynamics runs it: gather a batch of
windows (N_i + N_r + 1 steps) from the episode tensor, forward (warm-up + auto-regressive
rollout + loss), backward, gradient clipping, the non-finite check and the Adam step. The
figures are medians over the timed iterations after one untimed warm-up iteration. "outside"
is the share of the step spent neither in forward nor in backward (data gathering, clipping,
the finiteness check, the optimizer). The paper preset on a CPU is measured with a small batch
(--paper-batch); its windows/s is then for that batch, not for 512.
"""

import argparse
import math
import statistics
import time

import numpy as np
import torch

from tdcr_training.episode import Episode
from tdcr_training.models import Normalizer, build_model, prediction_loss
from tdcr_training.train_dynamics import load_config
from tdcr_training.windows import WindowSampler


def random_episodes(count=4, steps=3000, seed=0):
    """Random-walk episodes: the values do not change the cost of a step."""
    rng = np.random.default_rng(seed)
    episodes = []
    for _ in range(count):
        obs = np.cumsum(rng.normal(0, 1e-4, (steps, 24)), axis=0)
        episodes.append(Episode(obs, rng.normal(0, 1e-3, (steps, 9)), np.zeros((steps, 6))))
    return episodes


def measure(preset, batch_size, iterations, device, overrides=()):
    config = load_config(preset, overrides)
    train_config = config["train"]
    batch_size = batch_size or train_config["batch_size"]
    episodes = random_episodes()
    window = train_config["n_warmup"] + train_config["n_rollout"] + 1
    sampler = WindowSampler(episodes, window, device=device)
    normalizer = Normalizer.from_episodes(episodes)
    model = build_model(config["model"], train_config["n_warmup"], normalizer).to(device).train()
    optimizer = torch.optim.Adam(model.parameters(), lr=float(train_config["lr"]),
                                 weight_decay=float(train_config["weight_decay"]))
    weights = {k: float(v) for k, v in train_config["loss_weights"].items()}
    rng = np.random.default_rng(0)

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    phases = {"data": [], "forward": [], "backward": [], "rest": []}
    for it in range(iterations + 1):
        t0 = time.perf_counter()
        obs, cmd = sampler.batch(rng.choice(sampler.starts, batch_size))
        sync()
        t1 = time.perf_counter()
        loss, _ = prediction_loss(model(obs, cmd), obs[:, train_config["n_warmup"] + 1 :], weights)
        sync()
        t2 = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        sync()
        t3 = time.perf_counter()
        norm = torch.nn.utils.clip_grad_norm_(model.parameters(), float(train_config["grad_clip"]))
        if math.isfinite(loss.detach().item()) and math.isfinite(norm.item()):
            optimizer.step()
        sync()
        t4 = time.perf_counter()
        if it:
            for name, dt in zip(phases, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)):
                phases[name].append(dt)
    median = {k: statistics.median(v) for k, v in phases.items()}
    step = sum(median.values())
    return {
        "preset": preset,
        "parameters": sum(p.numel() for p in model.parameters()),
        "window": window,
        "batch": batch_size,
        "step_s": step,
        "windows_per_s": batch_size / step,
        "outside_share": (median["data"] + median["rest"]) / step,
        **{f"{k}_s": v for k, v in median.items()},
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper"])
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--paper-iterations", type=int, default=2)
    parser.add_argument("--paper-batch", type=int, default=8, help="batch for the paper preset on a CPU")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("overrides", nargs="*", metavar="section.key=value", help="applied to every preset")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    print(f"torch {torch.__version__}, device {device}, {torch.get_num_threads()} thread(s)"
          + (f", overrides {' '.join(args.overrides)}" if args.overrides else ""))
    for preset in args.presets:
        on_cpu_paper = preset == "paper" and device.type == "cpu"
        r = measure(preset, args.paper_batch if on_cpu_paper else None,
                    args.paper_iterations if on_cpu_paper else args.iterations, device, args.overrides)
        print(f"{r['preset']:>6}: {r['parameters']:>10,} parameters, window {r['window']}, batch {r['batch']}: "
              f"{r['windows_per_s']:8.1f} windows/s ({r['step_s'] * 1e3:.0f} ms/step: data {r['data_s'] * 1e3:.1f}, "
              f"forward {r['forward_s'] * 1e3:.0f}, backward {r['backward_s'] * 1e3:.0f}, "
              f"clip+check+Adam {r['rest_s'] * 1e3:.1f} ms); outside forward/backward {100 * r['outside_share']:.1f} %")


if __name__ == "__main__":
    main()
