# The ROS graphs this stack runs, described once. The launch files in launch/ and the
# Python runner (tdcr_bringup.graphs, used by `make demo` and the tests) both read this file.
#
# Each node: package and executable (as for `ros2 run`), the Python module behind the
# executable (the runner starts `python -m <module>` where ros2cli is not available),
# parameter files as <package>/<file> under that package's config/, parameter overrides and
# remappings; `lifecycle: true` marks managed (lifecycle) nodes. All nodes live in one namespace,
# tdcr_core.topics.NAMESPACE (/tdcr), unless the runner or the launch file is given another.

graphs:
  sim_neural:
    description: Simulated robot (MuJoCo, simulated mocap) tracked by the neural controller.
    nodes: [driver_sim, mocap_bridge, reference, neural_controller, visualizer]
  sim_jacobian:
    description: Simulated robot tracked by a Jacobian baseline (mode set in its parameters).
    nodes: [driver_sim, mocap_bridge, reference, jacobian_controller, visualizer]
  record_sim:
    description: Data recording on the simulated robot with the hybrid baseline.
    nodes: [driver_sim, mocap_bridge, reference, jacobian_controller, recorder, visualizer]
  real_neural:
    description: The real robot (PLC over Modbus/TCP, external mocap driver on mocap/pose) with the neural controller.
    nodes: [driver_plc, mocap_bridge, reference, neural_controller, visualizer]
  real_record:
    description: Data recording on the real robot with the hybrid baseline.
    nodes: [driver_plc, mocap_bridge, reference, jacobian_controller, recorder, visualizer]

nodes:
  driver_sim:
    name: driver
    package: tdcr_driver
    executable: driver_node
    module: tdcr_driver.driver_node
    parameter_files: [tdcr_driver/driver.yaml]
    parameters: {backend: sim}
    lifecycle: true
  driver_plc:
    name: driver
    package: tdcr_driver
    executable: driver_node
    module: tdcr_driver.driver_node
    parameter_files: [tdcr_driver/driver.yaml]
    parameters: {backend: plc}
    lifecycle: true
  mocap_bridge:
    name: mocap_bridge
    package: tdcr_mocap_bridge
    executable: mocap_bridge
    module: tdcr_mocap_bridge.bridge_node
    parameter_files: [tdcr_mocap_bridge/mocap_bridge.yaml]
  reference:
    name: reference
    package: tdcr_controller
    executable: reference_node
    module: tdcr_controller.reference_node
    parameter_files: [tdcr_controller/reference.yaml]
  jacobian_controller:
    name: jacobian_controller
    package: tdcr_controller
    executable: jacobian_controller
    module: tdcr_controller.jacobian_node
    parameter_files: [tdcr_controller/jacobian_controller.yaml]
  neural_controller:
    name: neural_controller
    package: tdcr_controller
    executable: neural_controller
    module: tdcr_controller.neural_node
    parameter_files: [tdcr_controller/neural_controller.yaml]
  recorder:
    name: recorder
    package: tdcr_bringup
    executable: recorder
    module: tdcr_bringup.recorder_node
    parameter_files: [tdcr_bringup/recorder.yaml]
  visualizer:
    name: visualizer
    package: tdcr_bringup
    executable: visualizer
    module: tdcr_bringup.visualizer_node
    parameter_files: [tdcr_bringup/visualizer.yaml]
