"""``estrip-app``: the live browser UI is not built yet; say so plainly instead of pretending."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    print(
        "estrip-app: the live browser app is not implemented yet; "
        "run scenes headless with 'estrip run static/scenes/crossing.json'",
        file=sys.stderr,
    )
    return 2


if __name__ == "__main__":
    sys.exit(main())
