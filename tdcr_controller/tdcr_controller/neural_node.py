"""Neural controller node: the exported policy and dynamics model (TorchScript) on the graph.

A drop-in swap for jacobian_controller: same topics, same ~/enable service, same safety rules
(tdcr_controller.controller_loop). Parameters (config/neural_controller.yaml): model_dir, the
exported model directory (dynamics.pt, policy.pt, metadata.json; refused with a clear message
when its metadata or checksums do not match this installation), constraint_mode, threads, and
the loop's timeouts and workspace.

    ros2 run tdcr_controller neural_controller --ros-args -p model_dir:=/path/to/model
"""

import sys

import torch

from tdcr_controller.controller_node import ControllerNode, run
from tdcr_controller.neural import NeuralController


def make_core(node):
    node.declare_parameter("model_dir", "")
    node.declare_parameter("constraint_mode", "rescale")
    node.declare_parameter("threads", 1)
    model_dir = node.get_parameter("model_dir").value
    if not model_dir:
        raise ValueError("parameter model_dir is not set: give the exported model directory")
    torch.set_num_threads(int(node.get_parameter("threads").value))
    core = NeuralController(model_dir, constraint_mode=node.get_parameter("constraint_mode").value)
    meta = core.metadata
    node.get_logger().info(
        f"model {model_dir}: dynamics {meta['dynamics']['kind']} hidden {meta['dynamics']['hidden_shape']}, "
        f"policy state {meta['policy']['state_shape']}, warm-up {core.n_warmup} ticks")
    return core


def main(args=None):
    return run(lambda: ControllerNode("neural_controller", NeuralController.name, make_core), "neural_controller", args)


if __name__ == "__main__":
    sys.exit(main())
