"""The shipped parameter files reach nodes running in a namespace, as the graphs run them."""

import pytest
import yaml

from tdcr_core.resources import config_path
from tdcr_testing.ros_fixtures import spin_until

pytestmark = [pytest.mark.ros, pytest.mark.timeout(60)]


def test_params_file_applies_to_a_namespaced_node(ros_context, launch_node, tmp_path):
    import rclpy
    from rcl_interfaces.srv import GetParameters

    document = yaml.safe_load(config_path("tdcr_mocap_bridge", "mocap_bridge.yaml").read_text())
    document["/**/mocap_bridge"]["ros__parameters"]["max_gap"] = 0.0321
    params_file = tmp_path / "mocap_bridge.yaml"
    params_file.write_text(yaml.safe_dump(document))
    bridge = launch_node("tdcr_mocap_bridge.bridge_node", name="mocap_bridge", namespace="/lab_a",
                         params_file=params_file)

    node = rclpy.create_node("parameter_probe", context=ros_context)
    client = node.create_client(GetParameters, "/lab_a/mocap_bridge/get_parameters")
    assert spin_until(ros_context, node, client.service_is_ready, timeout=30.0), bridge.output()
    future = client.call_async(GetParameters.Request(names=["max_gap"]))
    assert spin_until(ros_context, node, future.done, timeout=10.0)
    assert future.result().values[0].double_value == pytest.approx(0.0321)
    node.destroy_node()
