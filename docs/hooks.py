"""Build hooks of the documentation site (mkdocs.yml ``hooks``).

* The package's modules live in folders mapped onto one namespace (``env/`` is ``toa5g.env``, see pyproject.toml),
  which mkdocstrings cannot see in the source tree; ``on_startup`` lays that namespace out as links under
  ``build/docs-src/toa5g`` (the Python handler's ``paths`` in mkdocs.yml), so the API pages come from the source
  as it is.
* ``<!-- cli-help: COMMAND -->`` in a page becomes the help text of ``toa5g COMMAND`` (``<!-- cli-help: -->`` the
  top-level one), taken from the parser at build time, so the reference cannot drift from the flags.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MAPPED = {"env": "env", "estimators": "estimators", "radio": "radio", "assets": "assets"}
_HELP = re.compile(r"<!-- cli-help: ?([a-z]*) -->")


def on_startup(**_) -> None:  # before any plugin reads its config: mkdocstrings drops paths that do not exist
    tree = ROOT / "build" / "docs-src" / "toa5g"
    if tree.parent.exists():
        shutil.rmtree(tree.parent)
    tree.mkdir(parents=True)
    for item in (ROOT / "toa5g").iterdir():
        if item.name != "__pycache__":
            os.symlink(item, tree / item.name)
    for name, folder in MAPPED.items():
        os.symlink(ROOT / folder, tree / name)


def cli_help(command: str) -> str:
    """The help text of ``toa5g COMMAND`` (100 columns)."""
    from toa5g.cli import main

    out = io.StringIO()
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "100"
    try:
        with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
            main([command, "--help"] if command else ["--help"])
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return out.getvalue().rstrip()


def on_page_markdown(markdown: str, **_) -> str:
    return _HELP.sub(lambda m: "```text\n" + cli_help(m.group(1)) + "\n```", markdown)
