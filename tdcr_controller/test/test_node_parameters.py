"""The shipped parameter files of the reference and Jacobian nodes match the nodes' declarations."""

import pytest
import yaml

from tdcr_controller.resources import config_path, node_parameters


def _parameters(name, node):
    with open(config_path("tdcr_controller", name)) as stream:
        return node_parameters(yaml.safe_load(stream), node)


def test_reference_yaml_matches_the_node():
    from tdcr_controller.reference_node import PARAMETERS

    assert _parameters("reference.yaml", "reference") == PARAMETERS


def test_jacobian_yaml_matches_the_node_and_the_tuned_defaults():
    from tdcr_controller.controller_node import LOOP_PARAMETERS
    from tdcr_controller.jacobian_node import PARAMETERS

    values = _parameters("jacobian_controller.yaml", "jacobian_controller")
    flat = {**{k: v for k, v in values.items() if k != "workspace"},
            **{f"workspace.{k}": v for k, v in values["workspace"].items()}}
    assert flat == {**PARAMETERS, **LOOP_PARAMETERS}


@pytest.mark.parametrize("name, node", [("reference.yaml", "reference"),
                                        ("jacobian_controller.yaml", "jacobian_controller")])
def test_values_have_the_declared_types(name, node):  # ROS parameters are typed: 1 is not 1.0
    from tdcr_controller import jacobian_node, reference_node

    declared = {"reference": reference_node.PARAMETERS, "jacobian_controller": jacobian_node.PARAMETERS}[node]
    values = _parameters(name, node)
    for key, default in declared.items():
        assert type(values[key]) is type(default), f"{name}: {key} should be {type(default).__name__}"
