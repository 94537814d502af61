"""mkdocs hooks: the repository's README, LICENSE and CITATION.cff become pages of the site, and
the Sphinx roles of the docstrings (``:class:`Problem```) are shown as plain code.

The README links to ``docs/...`` from the repository root; in the site those pages sit beside
it, so the prefix is dropped.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parent.parent
_ROLE = re.compile(r":(?:class|func|meth|attr|data|mod|exc|obj):(?=<code>)")


def on_files(files: Files, config: Any) -> Files:
    readme = re.sub(r"\]\(docs/", "](", (ROOT / "README.md").read_text())
    files.append(File.generated(config, "readme.md", content=readme))
    for name in ("LICENSE", "CITATION.cff"):
        files.append(File.generated(config, name, abs_src_path=str(ROOT / name)))
    return files


def on_page_content(html: str, **kwargs: Any) -> str:
    return _ROLE.sub("", html)
