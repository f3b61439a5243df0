"""The documentation site: it builds with warnings as errors, renders an API entry for every
public name, refuses a broken link or a renamed function, and its pages' code runs."""

from __future__ import annotations

import importlib
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

import uvsopt

ROOT = Path(__file__).resolve().parents[1]


def _build(config: Path, site: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    # Never -q: it silences the warnings before --strict counts them, and the build passes.
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f",
                           str(config), "-d", str(site)], capture_output=True, text=True,
                          env=env, timeout=300)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("site")
    done = _build(ROOT / "mkdocs.yml", out)
    assert done.returncode == 0, done.stdout + done.stderr
    return out


def _resolve(path: str) -> Any:
    """The object a dotted path such as ``uvsopt.control.loop.STATUSES`` names."""
    parts = path.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for name in parts[cut:]:
            obj = getattr(obj, name)
        return obj
    raise LookupError(path)


def test_the_site_builds_strict_with_every_page(site: Path) -> None:
    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]
    pages = {next(iter(item.values())) for item in nav}
    on_disk = {p.name for p in (ROOT / "docs").glob("*.md")}
    assert on_disk <= pages, f"pages missing from the nav: {sorted(on_disk - pages)}"
    for page in pages:
        assert (site / page.removesuffix(".md") / "index.html").is_file() or page == "index.md"
    # the figures are in the site, and the pages show them
    figures = {p.name for p in (ROOT / "docs" / "figures").glob("*.png")}
    assert figures <= {p.name for p in (site / "figures").glob("*.png")}
    assert "figures/occlusion_demo_image.png" in (site / "getting_started" / "index.html"
                                                  ).read_text()


def test_every_public_name_has_a_rendered_api_entry(site: Path) -> None:
    html = (site / "reference" / "index.html").read_text(encoding="utf-8")
    ids = set(re.findall(r'id="(uvsopt(?:\.\w+)+)"', html))
    rendered = {id(_resolve(i)) for i in ids}
    missing = [name for name in uvsopt.__all__ if id(getattr(uvsopt, name)) not in rendered]
    assert not missing, f"no entry in docs/reference.md for uvsopt.{missing}"


@pytest.mark.parametrize(("page", "why"), [
    ("See [the results](no_such_page.md).", "a broken link"),
    ("::: uvsopt.scenario.no_such_function", "a renamed function"),
])
def test_a_broken_page_fails_the_build(page: str, why: str, tmp_path: Path) -> None:
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "index.md").write_text(f"# A page\n\n{page}\n")
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    config.update(docs_dir=str(docs), nav=["index.md"], hooks=[], exclude_docs="")
    config["plugins"][2]["mkdocstrings"]["handlers"]["python"]["paths"] = [str(ROOT)]
    (tmp_path / "mkdocs.yml").write_text(yaml.safe_dump(config))
    done = _build(tmp_path / "mkdocs.yml", tmp_path / "site")
    assert done.returncode != 0, f"{why} did not fail the build"


@pytest.mark.parametrize("page", ["getting_started.md", "own_arm.md"])
def test_the_code_of_the_guides_runs(page: str, tmp_path: Path,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    text = (ROOT / "docs" / page).read_text(encoding="utf-8")
    blocks = re.findall(r"^```python\n(.*?)^```", text, flags=re.M | re.S)
    assert blocks
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, Any] = {"__name__": f"docs_{page[:-3]}"}
    for code in blocks:  # one namespace per page: later blocks use earlier definitions
        exec(compile(code, str(ROOT / "docs" / page), "exec"), namespace)
