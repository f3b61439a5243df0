"""MkDocs hooks: pages whose single source lives outside ``docs/``.

``models/README.md`` (where each robot parameter comes from) and ``CHANGELOG.md`` stay where a
reader of the repository expects them; the site shows them as ``models.md`` and
``changelog.md`` without a copy to keep in step. A page's link to the repository file (which
works on disk and on a forge) becomes a link to the site's page.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]
OUTSIDE = {"models.md": ROOT / "models" / "README.md", "changelog.md": ROOT / "CHANGELOG.md"}


def on_files(files: Files, config: Any) -> Files:
    for uri, source in OUTSIDE.items():
        files.append(File.generated(config, uri, abs_src_path=str(source)))
    return files


def on_page_markdown(markdown: str, page: Any, config: Any, files: Files) -> str:
    if page.file.abs_src_path is None or Path(page.file.abs_src_path) in OUTSIDE.values():
        return markdown
    here = Path(page.file.abs_src_path).parent
    for uri, source in OUTSIDE.items():
        on_disk = Path(os.path.relpath(source, here)).as_posix()
        in_site = Path(os.path.relpath(Path(config["docs_dir"]) / uri, here)).as_posix()
        markdown = markdown.replace(f"]({on_disk})", f"]({in_site})")
    return markdown
