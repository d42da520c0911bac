"""``python -m environments [NAME_OR_FILE ...]``: run :func:`check_scene` and print the verdicts.

Without arguments every registered scenario and every bundled scene file is checked. Exit code
0 when all pass, 1 when any has a problem (each problem printed on its own line).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    """Check the named scenarios or files (default: all registered and bundled); exit code."""
    from environments.checker import check_scene
    from environments.generators import SCENES_DIR
    from environments.registry import names

    args = list(sys.argv[1:] if argv is None else argv)
    # (label, what to load): bundled files are shown by their name inside the package.
    targets = [(a, a) for a in args] or [(n, n) for n in names()] + [
        (f"environments/scenes/{p.name}", str(p)) for p in sorted(SCENES_DIR.glob("*.yaml"))]
    failed = 0
    for label, target in targets:
        problems = check_scene(target)
        print(f"{'ok  ' if not problems else 'FAIL'} {label}")
        for p in problems:
            print(f"     {p}")
        failed += bool(problems)
    print(f"{len(targets) - failed} of {len(targets)} scenarios pass check_scene")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
