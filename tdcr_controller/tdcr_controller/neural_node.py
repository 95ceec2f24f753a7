"""Neural controller node: the exported policy and dynamics model (TorchScript) on the graph.

A drop-in swap for jacobian_controller: same topics, same ~/enable service, same safety rules
(tdcr_controller.controller_loop). Parameters (node_schemas.NEURAL and LOOP, values in
config/neural_controller.yaml): model_dir, the
exported model directory (dynamics.pt, policy.pt, metadata.json; refused with a clear message
when its metadata or checksums do not match this installation), constraint_mode, threads, and
the loop's timeouts and workspace.

    ros2 run tdcr_controller neural_controller --ros-args -p model_dir:=/path/to/model
"""

import sys

import torch

from tdcr_controller.controller_node import run_controller
from tdcr_controller.neural import NeuralController
from tdcr_controller.node_schemas import NEURAL
from tdcr_core.parameters import load


def make_core(node):
    """The neural core from the node's parameters (node_schemas.NEURAL): the exported model, checked at load."""
    values = load(node, NEURAL)
    model_dir = values["model_dir"]
    if not model_dir:
        raise ValueError("parameter 'model_dir' is not set: give the exported model directory")
    torch.set_num_threads(values["threads"])
    core = NeuralController(model_dir, constraint_mode=values["constraint_mode"],
                            mismatch_limit=values["mismatch_limit"], mismatch_ticks=values["mismatch_ticks"])
    meta = core.metadata
    node.get_logger().info(
        f"model {model_dir}: dynamics {meta.dynamics.kind} hidden {meta.dynamics.hidden_shape}, "
        f"policy state {meta.policy.state_shape}, warm-up {core.n_warmup} ticks")
    return core


def main(args=None):
    """Run the neural controller node until SIGINT or SIGTERM; returns the exit status."""
    return run_controller("neural_controller", NeuralController.name, make_core, args)


if __name__ == "__main__":
    sys.exit(main())
