"""Placeholder for `driver` of furuta_hw: the real module replaces this file."""

from __future__ import annotations

import sys


def main(args: list[str] | None = None) -> int:
    print('furuta_hw driver: not implemented yet', file=sys.stderr)
    return 2


if __name__ == '__main__':
    sys.exit(main())
