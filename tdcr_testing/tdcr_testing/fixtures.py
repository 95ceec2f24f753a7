"""What every test directory's conftest.py imports: the ROS fixtures (tdcr_testing.ros_fixtures) and
the hypothesis profiles.

"ci" (the default, used by `make test`) is derandomized, so a test run draws the same examples every
time and CI cannot fail by chance; "fuzz" (scripts/fuzz.sh) draws new random examples on every run,
keeps failures in .hypothesis/ and prints how to reproduce them, so each one can be added to its
test as an explicit @example. HYPOTHESIS_PROFILE picks one.

    from tdcr_testing.fixtures import launch_node, ros_context, ros_domain_id, ros_env  # noqa: F401
"""

import os

from hypothesis import HealthCheck, settings

from tdcr_testing.ros_fixtures import launch_node, ros_context, ros_domain_id, ros_env

__all__ = ["launch_node", "ros_context", "ros_domain_id", "ros_env"]

settings.register_profile("ci", derandomize=True, database=None, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fuzz", derandomize=False, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
