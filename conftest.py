# Fixtures for every test directory of the workspace (packages' test/ and tests/), and the
# hypothesis profiles: "ci" (the default, used by `make test`) is derandomized, so a test run
# draws the same examples every time and CI cannot fail by chance; "fuzz" (scripts/fuzz.sh)
# draws new random examples on every run, keeps failures in .hypothesis/ and prints how to
# reproduce them, so each one can be added to its test as an explicit @example.
import os

from hypothesis import HealthCheck, settings

settings.register_profile("ci", derandomize=True, database=None, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fuzz", derandomize=False, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

pytest_plugins = ["tests.ros_fixtures"]
