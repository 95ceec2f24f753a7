"""Control-step latency of the neural controller (prints figures; never run in CI).

    python -m benchmarks.control_latency                    # cpu and paper sizes, in-process
    python -m benchmarks.control_latency --graph --model tdcr_bringup/models/cpu --seconds 30

In-process: one NeuralController step (its one TorchScript call: policy forward, constraint,
dynamics update; with the shape checks, the copy into the two input buffers and the view of u
that the node does) on ONE
thread, with what start-up allocated frozen for the garbage collector as in a node (run_node),
median and p99 over --steps steps after the warm-up, for models of the cpu and paper
preset sizes (random weights: the arithmetic is the same as for trained ones). Wall time, and
the thread's CPU time beside it: on a loaded machine the wall figures include the time the
thread waited for a core, the CPU figures do not. Each is also given as a ratio to the time needed just to read
the float32 weights of both networks once from main memory, at the bandwidth of a large numpy
copy measured here (bytes read + written per second) - a lower bound for a batch-1 forward
pass whose weights do not fit in the caches.

--graph: the loop on a real ROS graph (simulated driver, mocap bridge, reference node, neural
controller as separate processes over Fast DDS), from the enable on, once the graph is up (its
enable service ready and READY_TICKS ticks in a row answered in time), hop by hop (benchmarks/loop_timing.py): from
the tick (motor_state stamp) to motor_state, to the mocap frame that decides the tip pose, to
tip_pose, to motor_command, seen in an observer process, p50 / p99 / max; and the driver's own
deadline misses (the answer to tick k not there at tick k + 1) and command delay, from
driver_status.
"""

import argparse
import gc
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import yaml

from benchmarks.machine import cpu_name
from tdcr_core.constraint import DEFAULT_MODE
from tdcr_core.resources import config_path


def memory_bandwidth(megabytes=512, repeats=5):
    """Bytes per second moved by np.copyto of a large array (read + write), best of `repeats`."""
    src = np.ones(megabytes * (1 << 20) // 8)
    dst = np.empty_like(src)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        np.copyto(dst, src)
        best = min(best, time.perf_counter() - start)
    return 2 * src.nbytes / best


def build_model_dir(preset, directory):
    """An exported model directory of the preset's sizes with random weights."""
    from tdcr_training.export import export_dynamics, export_policy
    from tdcr_training.models import build_model
    from tdcr_training.policy import Policy, PolicyConfig

    dyn_cfg = yaml.safe_load(config_path("tdcr_training", f"dynamics_{preset}.yaml").read_text())
    pol_cfg = yaml.safe_load(config_path("tdcr_training", f"policy_{preset}.yaml").read_text())
    torch.manual_seed(0)
    dynamics = build_model(dyn_cfg["model"], dyn_cfg["train"]["n_warmup"]).eval()
    export_dynamics(dynamics, directory)
    norm = dynamics.normalizer
    policy = Policy(PolicyConfig(**pol_cfg["policy"]), dynamics.hidden_shape, norm.obs_mean.numpy(),
                    norm.obs_std.numpy())
    export_policy(policy, directory, {"train": {"n_warmup": dyn_cfg["train"]["n_warmup"]}})
    return sum(p.numel() for p in dynamics.parameters()), sum(p.numel() for p in policy.parameters())


def step_latency(model_dir, steps, gap=0.0):
    from tdcr_controller.neural import NeuralController
    from tdcr_core.trajectories import make_trajectory

    # Random weights predict nothing like the input: the watch still runs every tick, it never trips.
    controller = NeuralController(model_dir, mismatch_limit=float("inf"))
    trajectory = make_trajectory("O")
    rng = np.random.default_rng(0)
    o = np.concatenate([np.zeros(18), [0.05, 0.0, 0.76, 0.0, 0.1, 0.0]])
    for k in range(controller.n_warmup):
        controller.step(o, trajectory.window(k * 0.02))
    gc.collect()
    gc.freeze()  # as run_node does once a node is built: no collection walks torch and the model
    times, cpu = np.empty(steps), np.empty(steps)
    for k in range(steps):
        o_k = o + rng.normal(0, 1e-4, 24)
        window = trajectory.window(8.0 + k * 0.02)
        if gap:
            time.sleep(gap)  # idle, as a node waits between a tick's inputs
        start, start_cpu = time.perf_counter_ns(), time.thread_time_ns()
        controller.step(o_k, window)
        cpu[k] = (time.thread_time_ns() - start_cpu) * 1e-6
        times[k] = (time.perf_counter_ns() - start) * 1e-6
    gc.unfreeze()
    return times, cpu


def after_idle(gaps, steps):
    """The cpu preset's step after an idle wait of each gap [ms] before every step."""
    torch.set_num_threads(1)
    print("cpu preset, each step after an idle wait (time.sleep), as in a node that waits for the tick's tip pose:")
    print(f"{'wait':>8} {'median':>8} {'p99':>8} {'cpu median':>11} {'median / no wait':>17}")
    with tempfile.TemporaryDirectory() as directory:
        build_model_dir("cpu", directory)
        base = None
        for gap in gaps:
            times, cpu = step_latency(directory, steps, gap * 1e-3)
            median = np.median(times)
            base = base or median
            print(f"{gap:>6.1f}ms {median:>6.3f}ms {np.percentile(times, 99):>6.3f}ms {np.median(cpu):>9.3f}ms "
                  f"{median / base:>17.2f}")


def matrix_vector_products(model_dir, repeats=1000):
    """Median time [ms] of one tick's matrix-vector products alone, in torch and in numpy: one
    product y = W x + b (batch 1) per weight matrix of the two networks, as a tick computes them.

    The two libraries run the same products on their own BLAS (torch's MKL, numpy's OpenBLAS), so
    the pair says how much of a tick is the BLAS library's matrix-vector kernel on this CPU."""
    from tdcr_core.artifacts import load_controller_model

    dynamics, policy = load_controller_model(model_dir)[:2]
    matrices = [(weight.detach().clone(), torch.zeros(weight.shape[0]))
                for module in (dynamics, policy) for weight in module.parameters() if weight.dim() == 2]
    vectors = [torch.ones(1, weight.shape[1]) for weight, _ in matrices]
    arrays = [(weight.numpy(), bias.numpy()) for weight, bias in matrices]

    def in_torch():
        for (weight, bias), x in zip(matrices, vectors):
            torch.nn.functional.linear(x, weight, bias)

    def in_numpy():
        for (weight, bias), x in zip(arrays, vectors):
            weight @ x.numpy()[0] + bias

    figures = []
    with torch.inference_mode():
        for products in (in_torch, in_numpy):
            times = np.empty(repeats)
            for k in range(-repeats // 10, repeats):  # the first tenth warms the caches up
                start = time.perf_counter_ns()
                products()
                times[max(k, 0)] = (time.perf_counter_ns() - start) * 1e-6
            figures.append(float(np.median(times)))
    return len(matrices), *figures


def in_process(presets, steps):
    torch.set_num_threads(1)
    bandwidth = memory_bandwidth()
    print(f"memory bandwidth (numpy copy, read + write): {bandwidth / 1e9:.1f} GB/s; torch threads: "
          f"{torch.get_num_threads()}")
    print(f"{'preset':>6} {'dynamics':>11} {'policy':>11} {'weights':>9} {'stream':>8} "
          f"{'median':>8} {'p99':>8} {'median/stream':>14} {'cpu median':>11} {'cpu p99':>8}")
    products = {}
    for preset in presets:
        with tempfile.TemporaryDirectory() as directory:
            n_dyn, n_pol = build_model_dir(preset, directory)
            times, cpu = step_latency(directory, steps)
            products[preset] = matrix_vector_products(directory)
        weight_bytes = 4 * (n_dyn + n_pol)
        stream_ms = 1e3 * weight_bytes / bandwidth
        median, p99 = np.median(times), np.percentile(times, 99)
        print(f"{preset:>6} {n_dyn:>11,} {n_pol:>11,} {weight_bytes / 2**20:>7.1f}MB {stream_ms:>6.3f}ms "
              f"{median:>6.3f}ms {p99:>6.3f}ms {median / stream_ms:>14.2f} {np.median(cpu):>9.3f}ms "
              f"{np.percentile(cpu, 99):>6.3f}ms")
    print(f"({steps} steps each after the warm-up; one step = policy + constraint + dynamics update)")
    print("the step's matrix-vector products alone (batch 1, median per tick): torch's BLAS (MKL) against numpy's "
          f"(OpenBLAS) on {cpu_name()}")
    for preset, (count, torch_ms, numpy_ms) in products.items():
        print(f"{preset:>6} {count} products: torch {torch_ms:.3f} ms ({torch_ms / numpy_ms:.2f}x numpy), "
              f"numpy {numpy_ms:.3f} ms")


def levers(presets, steps, compare=500):
    """The one TorchScript call under each lever, interleaved tick by tick so that every variant
    sees the same load: thread CPU time median / p99, and the largest |u - u_scripted| [m/s] over
    the first `compare` ticks of one input sequence (each variant runs its own closed loop)."""
    from tdcr_core.artifacts import load_controller_model
    from tdcr_core.observation import OBS_DIM, POSE_DIM
    from tdcr_core.trajectories import make_trajectory

    torch.set_num_threads(1)
    print(f"levers: the raw call, {steps} ticks each, interleaved (thread CPU time, ms)")
    print(f"{'preset':>6} {'variant':<40} {'cpu median':>11} {'cpu p99':>8} {'max |du|':>9}")
    for preset in presets:
        with tempfile.TemporaryDirectory() as directory:
            build_model_dir(preset, directory)
            meta = load_controller_model(directory)[2]
            n_f, n_warmup = meta.n_f, meta.policy.n_warmup
            zeros = (torch.zeros(1, OBS_DIM), torch.zeros(1, n_f, POSE_DIM))
            variants = {
                "scripted, no_grad": (_lever_step(directory, "scripted"), torch.no_grad),
                "scripted, inference_mode": (_lever_step(directory, "scripted"), torch.inference_mode),
                "frozen, inference_mode": (_lever_step(directory, "frozen"), torch.inference_mode),
                "frozen + optimize_for_inference": (_lever_step(directory, "optimize_for_inference"),
                                                    torch.inference_mode),
                "frozen + trimmed (shipped)": (_lever_step(directory, "trimmed"), torch.inference_mode),
                "trimmed + transposed linear weights": (_lever_step(directory, "transposed"), torch.inference_mode),
                "trimmed, executor optimisation off": (
                    _first_calls_under(torch.jit.optimized_execution(False), _lever_step(directory, "trimmed"), zeros),
                    torch.inference_mode),
                "trimmed, legacy executor": (
                    _first_calls_under(_LegacyExecutor(), _lever_step(directory, "trimmed"), zeros),
                    torch.inference_mode)}
        trajectory = make_trajectory("O")
        rng = np.random.default_rng(0)
        o = np.concatenate([np.zeros(18), [0.05, 0.0, 0.76, 0.0, 0.1, 0.0]])
        inputs = [(torch.tensor(o + rng.normal(0, 1e-4, OBS_DIM), dtype=torch.float32)[None],
                   torch.tensor(trajectory.window(8.0 + k * 0.02)[:n_f], dtype=torch.float32)[None])
                  for k in range(min(steps, compare))]
        cpu = {name: np.empty(steps) for name in variants}
        outputs = {name: [] for name in variants}
        for step, mode in variants.values():
            with mode():
                for _ in range(n_warmup):
                    step.warm(*inputs[0])
        for k in range(steps):
            o_k, r_k = inputs[k % len(inputs)]
            for name, (step, mode) in variants.items():
                with mode():
                    start = time.thread_time_ns()
                    u, _ = step(o_k, r_k)
                    cpu[name][k] = (time.thread_time_ns() - start) * 1e-6
                if k < compare:
                    outputs[name].append(u.numpy().copy())
        reference = np.array(outputs["scripted, no_grad"])
        for name in variants:
            du = np.abs(np.array(outputs[name]) - reference).max()
            print(f"{preset:>6} {name:<40} {np.median(cpu[name]):>9.3f}ms {np.percentile(cpu[name], 99):>6.3f}ms "
                  f"{du:>9.1e}")


_METHODS = ["warm", "hold", "reset"]


def _lever_step(directory, how):
    """The control step of a model directory: scripted, frozen, frozen by optimize_for_inference,
    trimmed (what NeuralController runs), or trimmed with its linear layers on transposed weights."""
    from tdcr_controller.neural import script_control_step
    from tdcr_core.artifacts import load_controller_model

    dynamics, policy, meta = load_controller_model(directory)
    if how in ("trimmed", "transposed"):
        step = script_control_step(dynamics, policy, meta.u_max, DEFAULT_MODE)
        if how == "transposed":  # the rewrite optimize_for_inference makes for linear layers
            for method in (step.forward, step.warm, step.hold):
                torch._C._jit_pass_transpose_frozen_linear(method.graph)
        return step
    step = script_control_step(dynamics, policy, meta.u_max, DEFAULT_MODE, freeze=False)
    if how == "frozen":
        return torch.jit.freeze(step, preserved_attrs=_METHODS)
    if how == "optimize_for_inference":  # it freezes the module itself
        return torch.jit.optimize_for_inference(step, other_methods=_METHODS)
    return step


def _first_calls_under(switch, step, inputs):
    """A method's executor is chosen at its first calls: make them under the switch."""
    from tdcr_controller.neural import optimise_tick_methods

    with switch:
        optimise_tick_methods(step, *inputs)
    return step


class _LegacyExecutor:
    """TorchScript's legacy graph executor instead of the profiling one, while entered."""

    def __enter__(self):
        self.previous = torch._C._jit_set_profiling_executor(False)

    def __exit__(self, *exc):
        torch._C._jit_set_profiling_executor(self.previous)


READY_TICKS = 25  # ticks in a row the controller answers in time before the graph counts as up


def on_graph(model_dir, seconds, startup_timeout=60.0):
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from std_srvs.srv import SetBool

    from benchmarks.loop_timing import LoopTiming, report
    from tdcr_bringup.graphs import GraphProcesses, load_graph
    from tdcr_core.topics import ENABLE_SERVICE, NAMESPACE

    rclpy.init()
    node = rclpy.create_node("latency_observer", namespace=NAMESPACE)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    timing = LoopTiming(node)
    overrides = {"driver_sim": {"autostart": True}, "reference": {"trajectory": "O", "speed": 1.0},
                 "neural_controller": {"model_dir": str(Path(model_dir).resolve())}}
    log_dir = Path(tempfile.mkdtemp(prefix="control_latency_"))
    processes = GraphProcesses(load_graph("sim_neural"), log_dir=log_dir, overrides=overrides)
    processes.start()
    try:
        client = node.create_client(SetBool, f"neural_controller/{ENABLE_SERVICE}")
        deadline = time.monotonic() + startup_timeout
        # Ready: the enable service is up and the controller answers every tick (with zero, not
        # enabled yet), so discovery between the nodes is complete.
        timing.start()
        while not client.service_is_ready() or timing.answered_in_a_row() < READY_TICKS:
            if time.monotonic() > deadline or processes.dead():
                raise RuntimeError(f"graph did not come up (logs in {log_dir})")
            executor.spin_once(timeout_sec=0.1)
        future = client.call_async(SetBool.Request(data=True))
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        timing.start()
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        timing.stop()
    finally:
        processes.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    summary = timing.summary()
    if summary["hops"]["tick -> motor_command"] is None:
        raise RuntimeError(f"no motor_command matched a tick (logs in {log_dir})")
    print(f"graph sim_neural, {seconds:.0f} s (receive times in an observer):")
    print(report(summary))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["cpu", "paper"], choices=["cpu", "paper"])
    parser.add_argument("--steps", type=int, default=2000, help="timed control steps per preset (>= 1000)")
    parser.add_argument("--graph", action="store_true", help="also measure the tick latency on a ROS graph")
    parser.add_argument("--model", type=Path, default=None,
                        help="model directory for --graph (default: random weights of the cpu size)")
    parser.add_argument("--seconds", type=float, default=30.0, help="--graph measuring time")
    parser.add_argument("--no-in-process", action="store_true")
    parser.add_argument("--idle", nargs="+", type=float, metavar="MS",
                        help="also time the cpu preset's step after an idle wait of each MS before every step "
                             "(give 0 first, the figure the others are divided by)")
    parser.add_argument("--levers", action="store_true",
                        help="also compare variants of the call (grad mode, freeze, executor, optimize_for_inference)")
    args = parser.parse_args()
    if args.steps < 1000:
        parser.error("--steps must be at least 1000")
    if not args.no_in_process:
        in_process(args.presets, args.steps)
    if args.idle:
        after_idle(args.idle, args.steps)
    if args.levers:
        levers(args.presets, args.steps)
    if args.graph:
        if args.model is not None:
            on_graph(args.model, args.seconds)
        else:
            with tempfile.TemporaryDirectory() as directory:
                build_model_dir("cpu", directory)
                on_graph(directory, args.seconds)


if __name__ == "__main__":
    main()
