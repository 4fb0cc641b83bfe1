"""The README's headline table, copied from ``results/headline.json``.

The README holds the table between two markers::

    <!-- headline: claim_a claim_b ... -->
    | claim | what | value [95 % CI] | n |
    ...
    <!-- /headline -->

The opening marker names the claims, in the order the table shows them. ``python -m
evf_rl.reproduce.headline README.md`` rewrites the table from the headline file (``make results``
runs it last); :func:`readme_table_is_current` is what the test suite checks.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from evf_rl.reproduce.claims import headline_table
from evf_rl.utils.io import atomic_write_text

__all__ = ["main", "readme_table_is_current", "render_readme"]

_BLOCK = re.compile(r"<!-- headline: ([^>]*?) -->\n(.*?)<!-- /headline -->", re.S)


def render_readme(readme: str, headline: dict[str, dict]) -> str:
    """``readme`` with its headline block's table regenerated from ``headline``.

    Raises:
        ValueError: the README has no headline block, or names a claim the headline file lacks.
    """
    match = _BLOCK.search(readme)
    if match is None:
        raise ValueError("the README has no '<!-- headline: NAMES -->' ... '<!-- /headline -->' block")
    names = match.group(1).split()
    missing = [n for n in names if n not in headline]
    if missing:
        raise ValueError(f"the README's headline block names claims that results/headline.json lacks: {missing}")
    block = f"<!-- headline: {' '.join(names)} -->\n{headline_table(headline, names)}\n<!-- /headline -->"
    return readme[:match.start()] + block + readme[match.end():]


def readme_table_is_current(readme: str, headline: dict[str, dict]) -> bool:
    """Whether the README's headline table equals the one ``headline`` makes."""
    return render_readme(readme, headline) == readme


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m evf_rl.reproduce.headline", description=__doc__.splitlines()[0])
    parser.add_argument("readme", type=Path, help="the README to update in place")
    parser.add_argument("--headline", type=Path, default=Path("results/headline.json"))
    args = parser.parse_args(argv)
    text = render_readme(args.readme.read_text(), json.loads(args.headline.read_text()))
    atomic_write_text(args.readme, text)
    print(f"wrote the headline table of {args.readme} from {args.headline}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
