"""Jacobian baseline controller node (feedback, feedforward, hybrid or pd; see tdcr_controller.jacobian).

Same topics, ~/enable service and safety rules as the neural controller
(tdcr_controller.controller_node / controller_loop). Parameters (node_schemas.JACOBIAN and LOOP,
values in config/jacobian_controller.yaml):
mode, the gains k_p, k_ff, k_d, rotation_weight, damping, constraint_mode, geometry_file (a
YAML file with a `geometry` section for the nominal PCC model; empty: the simulated robot's),
and the loop's timeouts and workspace.

    ros2 run tdcr_controller jacobian_controller --ros-args -p mode:=feedback -p k_p:=3.0
"""

import sys

from tdcr_controller import jacobian
from tdcr_controller.controller_node import run_controller
from tdcr_controller.node_schemas import JACOBIAN
from tdcr_core import pcc
from tdcr_core.parameters import load


def make_core(node):
    """The Jacobian core from the node's parameters (node_schemas.JACOBIAN); names the node's kind by its mode."""
    values = load(node, JACOBIAN)
    geometry_file = values["geometry_file"]
    geometry = pcc.load_geometry(geometry_file) if geometry_file else pcc.nominal_geometry()
    core = jacobian.JacobianController(
        mode=values["mode"], k_p=float(values["k_p"]), k_ff=float(values["k_ff"]), k_d=float(values["k_d"]),
        rotation_weight=float(values["rotation_weight"]), damping=float(values["damping"]), geometry=geometry,
        constraint_mode=values["constraint_mode"])
    node.kind = core.name  # controller_status names the mode, e.g. jacobian_hybrid
    node.get_logger().info(
        f"{core.name}: k_p {core.k_p} 1/s, k_ff {core.k_ff}, k_d {core.k_d}, rotation weight "
        f"{core.rotation_weight} m/rad, damping {core.damping}; PCC length {geometry.total_length:.3f} m")
    return core


def main(args=None):
    """Run the Jacobian controller node until SIGINT or SIGTERM; returns the exit status."""
    return run_controller("jacobian_controller", "jacobian", make_core, args)


if __name__ == "__main__":
    sys.exit(main())
