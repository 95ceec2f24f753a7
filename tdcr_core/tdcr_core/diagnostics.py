"""/diagnostics (diagnostic_msgs/DiagnosticArray) for every node of the stack, built one way.

The driver, both controllers and the mocap bridge publish their state here besides their own
status topics, so rqt_robot_monitor and Foxglove show it. Imports message classes only (no
rclpy node code), as tdcr_core.conversions does.

    array = diagnostic_array(stamp, "neural_controller: control", level, message, "tdcr", {"state": 2})
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

DIAGNOSTICS_TOPIC = "/diagnostics"
DIAGNOSTICS_PERIOD = 1.0  # [s] between periodic messages; state changes go out at once
OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR

# tdcr_msgs/ControllerStatus.state -> level: idle is a normal state, a hold (stale input) a warning.
CONTROLLER_LEVELS = {0: OK, 1: OK, 2: WARN, 3: ERROR}
CONTROLLER_STATE_NAMES = {0: "idle", 1: "running", 2: "hold", 3: "fault"}


def diagnostic_array(stamp, name, level, message, hardware_id, values):
    """A DiagnosticArray holding one status; `values` (mapping) become KeyValue strings."""
    status = DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id)
    status.values = [KeyValue(key=str(key), value=str(value)) for key, value in values.items()]
    array = DiagnosticArray()
    array.header.stamp = stamp
    array.status = [status]
    return array


def controller_diagnostics(stamp, node_name, kind, state, reason, position_error, rotation_error):
    """The diagnostics of a controller node from the fields of its ControllerStatus."""
    label = CONTROLLER_STATE_NAMES.get(state, str(state))
    return diagnostic_array(
        stamp, f"{node_name}: control", CONTROLLER_LEVELS.get(state, ERROR),
        f"{label}: {reason}" if reason else label, "tdcr",
        {"controller": kind, "state": label, "reason": reason,
         "position_error_m": f"{position_error:.6g}", "rotation_error_rad": f"{rotation_error:.6g}"})
