"""Find a package's installed files (config, the shipped model), falling back to the source tree."""

from pathlib import Path

SHIPPED_MODEL = ("tdcr_bringup", "models/cpu")  # the exported model the graphs and tools use by default


def package_path(package: str, relative: str) -> Path:
    """Path of `relative` (e.g. "config/plant.yaml") in a workspace package: the installed share
    directory first, then the source tree (a checkout used without `colcon build`)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

        try:
            candidate = Path(get_package_share_directory(package)) / relative
            if candidate.exists():
                return candidate
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    source = Path(__file__).resolve().parents[2] / package / relative
    if source.exists():
        return source
    raise FileNotFoundError(f"{relative!r} of package {package!r} not found")


def config_path(package: str, name: str) -> Path:
    """Path of `config/<name>` of a workspace package (share directory first, then source)."""
    return package_path(package, f"config/{name}")


def shipped_model_dir() -> Path:
    """The shipped model's directory (tdcr_bringup's models/cpu)."""
    return package_path(*SHIPPED_MODEL)


def node_parameters(document: dict, node_name: str) -> dict:
    """The `ros__parameters` of `node_name` in a ROS 2 parameter file already parsed from YAML.

    Accepts the keys ROS accepts for a node: `/**/<name>` (any namespace), `/<ns>/<name>` and
    `<name>`; raises KeyError naming the node if none is there.
    """
    for key, entry in document.items():
        if key.rsplit("/", 1)[-1] == node_name and isinstance(entry, dict) and "ros__parameters" in entry:
            return entry["ros__parameters"]
    raise KeyError(f"no `/**/{node_name}: ros__parameters:` section (keys: {', '.join(map(str, document))})")
