"""MkDocs hooks: the README is a page of the site, read from the repository (one source), its links,
written for the repository, rewritten for the site (the parameter table and CONTRIBUTING are
included by pymdownx.snippets: they link nowhere)."""

from __future__ import annotations

import re
from pathlib import Path

# a link of README.md (from the repository root) -> the same page in the site (from docs/)
_README_LINKS = {"generated/PARAMETERS.md": "parameters.md", "CONTRIBUTING.md": "contributing.md"}
_LINK = re.compile(r"\]\(([^)#\s]+)(#[^)]*)?\)")


def _site_link(match: re.Match) -> str:
    target, anchor = match.group(1), match.group(2) or ""
    if target in _README_LINKS:
        return f"]({_README_LINKS[target]}{anchor})"
    if target.startswith("docs/"):
        return f"]({target.removeprefix('docs/')}{anchor})"
    return match.group(0)


def on_page_markdown(markdown: str, page, config, files) -> str:
    if page.file.src_uri != "readme.md":
        return markdown
    readme = Path(config["config_file_path"]).parent / "README.md"
    return _LINK.sub(_site_link, readme.read_text(encoding="utf-8"))
