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
