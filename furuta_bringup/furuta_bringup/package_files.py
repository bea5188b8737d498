"""Files shipped with furuta_bringup: parameter presets, the URDF, the Foxglove layout."""

from __future__ import annotations

from pathlib import Path

from furuta_core.errors import FurutaError


class PackageFileError(FurutaError):
    """A file furuta_bringup ships is neither in the source tree nor in the ament index."""


def package_file(*parts: str) -> Path:
    """A file of furuta_bringup: beside the module (source tree), else its share directory
    (a colcon install, found through the ament index)."""
    source = Path(__file__).resolve().parents[1].joinpath(*parts)
    if source.is_file():
        return source
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('furuta_bringup')).joinpath(*parts)
    except Exception:  # noqa: BLE001 - no ament index, or the package is not in it
        raise PackageFileError(f'cannot find furuta_bringup/{"/".join(parts)} (neither in the '
                               'source tree nor in the ament index)') from None


def config_file(name: str) -> Path:
    """``furuta_bringup/config/<name>``: a parameter preset such as ``paper_rig.yaml``."""
    return package_file('config', name)
