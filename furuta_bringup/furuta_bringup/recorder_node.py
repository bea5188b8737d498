"""Placeholder for `recorder` of furuta_bringup: the real module replaces this file."""

from __future__ import annotations

import sys


def main(args: list[str] | None = None) -> int:
    print('furuta_bringup recorder: not implemented yet', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
