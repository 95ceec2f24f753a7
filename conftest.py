# Fixtures for every test directory of the workspace (packages' test/ and tests/).
pytest_plugins = ["tests.ros_fixtures"]
