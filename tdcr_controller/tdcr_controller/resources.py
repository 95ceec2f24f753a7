"""Find a package's installed config files, falling back to the source tree."""

from pathlib import Path


def config_path(package: str, name: str) -> Path:
    """Path of `config/<name>` of a workspace package (share directory first, then source)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            candidate = Path(get_package_share_directory(package)) / "config" / name
            if candidate.exists():
                return candidate
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    source = Path(__file__).resolve().parents[2] / package / "config" / name
    if source.exists():
        return source
    raise FileNotFoundError(f"config file {name!r} of package {package!r} not found")


def node_parameters(document: dict, node_name: str) -> dict:
    """The `ros__parameters` of `node_name` in a ROS 2 parameter file already parsed from YAML.

    Accepts the keys ROS accepts for a node: `/**/<name>` (any namespace), `/<ns>/<name>` and
    `<name>`; raises KeyError naming the node if none is there.
    """
    for key, entry in document.items():
        if key.rsplit("/", 1)[-1] == node_name and isinstance(entry, dict) and "ros__parameters" in entry:
            return entry["ros__parameters"]
    raise KeyError(f"no `/**/{node_name}: ros__parameters:` section (keys: {', '.join(map(str, document))})")
