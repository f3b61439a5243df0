"""MkDocs hooks: pages whose single source lives outside ``docs/``.

``models/README.md`` (where each robot parameter comes from) and ``CHANGELOG.md`` stay where a
reader of the repository expects them; the site shows them as ``models.md`` and
``changelog.md`` without a copy to keep in step.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[1]
OUTSIDE = {"models.md": ROOT / "models" / "README.md", "changelog.md": ROOT / "CHANGELOG.md"}


def on_files(files: Files, config: Any) -> Files:
    for uri, source in OUTSIDE.items():
        files.append(File.generated(config, uri, abs_src_path=str(source)))
    return files
