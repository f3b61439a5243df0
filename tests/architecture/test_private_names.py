"""No module uses another module's private names: a test over the package's syntax trees.

A private name (one leading underscore, not a dunder) is what a module keeps to itself. Another
module of the package importing it (``from uvsopt.x import _helper``) or reading it off an
object (``predictor._cache``) couples the two through what neither promised; when such a name
is needed elsewhere it becomes public (named without the underscore, documented).

An attribute read ``obj._name`` counts when ``_name`` is defined (as a function, class,
method, module-level or ``self.`` attribute) in some module of the package other than the one
reading it. ``self._x`` and ``cls._x`` are a class's own; names defined by third-party
libraries (tornado's ``_request_summary``) are not the package's to rename.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "uvsopt"


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _modules(package: Path) -> dict[str, ast.Module]:
    out = {}
    for path in sorted(package.rglob("*.py")):
        rel = path.relative_to(package.parent).with_suffix("")
        name = ".".join(rel.parts).removesuffix(".__init__")
        out[name] = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    return out


def _defined_private_names(tree: ast.Module) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return {n for n in names if _private(n)}


def _violations(package: Path = PACKAGE) -> list[str]:
    modules = _modules(package)
    defined = {name: _defined_private_names(tree) for name, tree in modules.items()}
    found = []
    for name, tree in modules.items():
        own = defined[name]
        elsewhere = set().union(*(d for m, d in defined.items() if m != name)) - own
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and (
                    node.module == "uvsopt" or node.module.startswith("uvsopt.")):
                for alias in node.names:
                    if _private(alias.name):
                        found.append(f"{name}:{node.lineno} imports {node.module}.{alias.name}")
            elif isinstance(node, ast.Attribute) and _private(node.attr):
                base = node.value
                if isinstance(base, ast.Name) and base.id in ("self", "cls"):
                    continue
                if node.attr in elsewhere:
                    found.append(f"{name}:{node.lineno} reads {ast.unparse(node)}")
    return found


def test_no_module_uses_another_modules_private_names():
    found = _violations()
    assert not found, "private names used across modules:\n" + "\n".join(found)


def test_the_check_sees_a_private_import_and_a_private_attribute(tmp_path):
    # The check itself must be able to fail: a planted pair of modules is caught.
    pkg = tmp_path / "uvsopt"
    (pkg / "a").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "__init__.py").write_text("")
    (pkg / "a" / "one.py").write_text("def _helper():\n    return 1\n\n"
                                      "class Box:\n    def __init__(self):\n"
                                      "        self._cache = 0\n")
    (pkg / "two.py").write_text("from uvsopt.a.one import Box, _helper\n\n"
                                "def peek(b: Box) -> int:\n    return b._cache + _helper()\n")
    found = _violations(pkg)
    assert any("imports uvsopt.a.one._helper" in f for f in found)
    assert any("reads b._cache" in f for f in found)
