"""The documentation site: every code block marked runnable runs, every page is in the navigation, the README's
links land on pages, and the build hook renders each command's help."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
MARK = "<!-- runnable -->"
_BLOCK = re.compile(re.escape(MARK) + r"\n```(python|bash)\n(.*?)^```", re.S | re.M)


def runnable_blocks() -> list[tuple[str, str, str]]:
    """(page:index, language, code) of every block that follows the runnable mark."""
    out = []
    for page in sorted(DOCS.rglob("*.md")):
        text = page.read_text(encoding="utf-8")
        found = _BLOCK.findall(text)
        assert len(found) == text.count(MARK), f"{page}: a runnable mark not right before a python/bash block"
        out += [(f"{page.relative_to(DOCS)}:{i}", lang, code) for i, (lang, code) in enumerate(found)]
    return out


BLOCKS = runnable_blocks()


def test_the_docs_mark_their_runnable_examples():
    pages = {name.split(":")[0] for name, _, _ in BLOCKS}
    assert {"getting-started.md", "guides/estimators.md"} <= pages and len(BLOCKS) >= 6


@pytest.mark.parametrize(("name", "language", "code"), BLOCKS, ids=[b[0] for b in BLOCKS])
def test_a_runnable_doc_block_runs(name, language, code, tmp_path):
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
           "TOA5G_RESULTS_DIR": str(tmp_path / "results")}
    argv = [sys.executable, "-c", code] if language == "python" else ["bash", "-euo", "pipefail", "-c", code]
    done = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"{name} failed ({done.returncode}):\n{done.stdout[-2000:]}\n{done.stderr[-3000:]}"


def _nav_pages(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    if isinstance(node, dict):
        return [p for v in node.values() for p in _nav_pages(v)]
    return [p for v in node for p in _nav_pages(v)]


def test_every_page_is_in_the_navigation_and_the_readme_links_land():
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text(encoding="utf-8").replace("!!python", "#"))
    nav = set(_nav_pages(config["nav"]))
    pages = {str(p.relative_to(DOCS)) for p in DOCS.rglob("*.md")}
    assert pages == nav, (sorted(pages - nav), sorted(nav - pages))
    links = re.findall(r"\]\((docs/[^)#]+)", (ROOT / "README.md").read_text(encoding="utf-8"))
    assert len(links) >= 8
    for link in links:
        assert (ROOT / link).is_file(), link


def test_the_build_hook_renders_every_commands_help():
    spec = importlib.util.spec_from_file_location("toa5g_docs_hooks", DOCS / "hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    page = "\n".join(f"<!-- cli-help: {c} -->" for c in ("", "replay", "export", "hover", "track", "sweep",
                                                          "report", "check", "place"))
    rendered = hooks.on_page_markdown(page)
    assert "cli-help" not in rendered and rendered.count("```text\nusage: toa5g") == 9
    assert "--export-dir" in hooks.cli_help("replay") and "what the numbers mean" in hooks.cli_help("replay")
