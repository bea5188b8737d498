"""The stack's Fast DDS profile file (``fastdds_profiles.xml``): a 50 ms heartbeat period for
reliable writers, so that a reliable reader's lost sample is resent while the writer still
holds it (docs/recording.md, "QoS")."""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path

#: the variable Fast DDS 2.14 (the Jazzy wheels' libfastrtps) reads its profile file from
PROFILES_ENV = 'FASTRTPS_DEFAULT_PROFILES_FILE'

#: the file Fast DDS loads from the working directory when PROFILES_ENV is unset
CWD_PROFILES = 'DEFAULT_FASTRTPS_PROFILES.xml'


def profiles_file() -> Path:
    """The profile file furuta_ros ships (beside this module, as package data)."""
    return Path(str(files('furuta_ros').joinpath('fastdds_profiles.xml')))


def use_stack_profiles() -> None:
    """Have this process's Fast DDS load :func:`profiles_file`, unless the user chose a file.

    Call before the process's first DDS participant (rclpy.init): Fast DDS reads the
    variable once per process. Child processes inherit it.
    """
    if PROFILES_ENV not in os.environ and not Path(CWD_PROFILES).is_file():
        os.environ[PROFILES_ENV] = str(profiles_file())
