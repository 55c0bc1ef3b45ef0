#!/usr/bin/env python
"""``python scripts/env_docs.py [--check]``: write (or check) the environment's Arguments table.

The table (:func:`ffarm.environments.arguments.markdown_table` of the arguments' one definition, the
fields of ``EnvConfig``) stands in two places: the ``## Arguments`` section of the docstring of
``src/ffarm/environments/arm.py`` and the ``<!-- arguments:start -->`` ... ``<!-- arguments:end -->``
block of ``docs/environment.md``. With ``--check`` nothing is written: exit 1, naming the stale files,
if either differs (``tests/test_env.py`` checks the same). Run it after changing an argument.
"""

import sys
from pathlib import Path

from ffarm.environments.arguments import env_arguments, markdown_table

ROOT = Path(__file__).resolve().parents[1]
INDENT = "    "


def _docstring(text: str, table: str) -> str:
    """``arm.py`` with the table of its docstring's Arguments section replaced."""
    start, end = f"{INDENT}## Arguments\n\n", f"\n\n{INDENT}## Version History"
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return head + start + "\n".join(INDENT + row for row in table.splitlines()) + end + tail


def _docs(text: str, table: str) -> str:
    """``docs/environment.md`` with its arguments block replaced."""
    start, end = "<!-- arguments:start -->", "<!-- arguments:end -->"
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return f"{head}{start}\n{table}\n{end}{tail}"


def main(argv: list[str]) -> int:
    table = markdown_table(env_arguments())
    stale = []
    for path, render in ((ROOT / "src/ffarm/environments/arm.py", _docstring), (ROOT / "docs/environment.md", _docs)):
        text = path.read_text()
        new = render(text, table)
        if new != text:
            stale.append(str(path))
            if "--check" not in argv:
                path.write_text(new)
    if stale and "--check" in argv:
        print(f"stale Arguments tables in {', '.join(stale)}; run python scripts/env_docs.py", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
