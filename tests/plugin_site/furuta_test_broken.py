"""A plugin module that cannot be imported: the registry must name it, not crash."""

from __future__ import annotations

import furuta_no_such_module  # noqa: F401

Anything = object
