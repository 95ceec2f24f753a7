"""The shared test fixtures (ROS graphs on an isolated domain) and the hypothesis profile."""

from tdcr_testing.fixtures import launch_node, ros_context, ros_domain_id, ros_env  # noqa: F401 (fixtures)
