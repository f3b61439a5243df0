"""The examples of docs/api.md and README.md run, and docs/api.md covers the public API.

Every ```python block is one test case, run in a fresh namespace in a temporary working
folder, named after the nearest heading above it. A block that raises (a failed ``assert``
included) fails its case, so a stale example breaks the suite. Snippets that are not meant to
run are written as ```text (or ```sh, ```toml) and are not collected.

The signatures written in the ```text blocks of docs/api.md are checked against the code
(parameter names, kinds and literal defaults), so a changed default shows up here too.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

import uvsopt

ROOT = Path(__file__).resolve().parent.parent
API = ROOT / "docs" / "api.md"
README = ROOT / "README.md"

_FENCE = re.compile(r"^(`{3,})\s*([\w+-]*)")
_HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*#*\s*$")


@dataclass(frozen=True)
class Block:
    """One fenced code block of a markdown file."""

    path: Path
    line: int  # 1-based line of the first code line
    heading: str
    lang: str
    code: str


def blocks(path: Path) -> list[Block]:
    """The fenced code blocks of ``path``, with the heading each one sits under."""
    out: list[Block] = []
    heading, fence, lang, start, body = "top", "", "", 0, []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if fence:
            if line.strip() == fence:
                out.append(Block(path, start, heading, lang, "\n".join(body) + "\n"))
                fence = ""
            else:
                body.append(line)
            continue
        m = _FENCE.match(line.strip())
        if m:
            fence, lang, start, body = m.group(1), m.group(2).lower(), i + 1, []
            continue
        h = _HEADING.match(line)
        if h:
            heading = h.group(2)
    if fence:
        raise AssertionError(f"{path.name}: the code block opened at line {start - 1} never closes")
    return out


def _slug(text: str) -> str:
    return re.sub(r"[^0-9a-z_]+", "-", text.lower().replace("`", "")).strip("-") or "block"


def python_cases(path: Path) -> list[pytest.param]:
    """One pytest parameter per python block, id from its heading (numbered when repeated)."""
    seen: dict[str, int] = {}
    cases = []
    for b in blocks(path):
        if b.lang not in ("python", "py"):
            continue
        base = f"{path.stem}:{_slug(b.heading)}"
        seen[base] = seen.get(base, 0) + 1
        cases.append(pytest.param(b, id=base if seen[base] == 1 else f"{base}-{seen[base]}"))
    return cases


def run_block(block: Block) -> dict:
    """Execute a block as a fresh module; return its namespace."""
    namespace: dict = {"__name__": "__docs_example__"}
    # Padding keeps the line numbers of tracebacks those of the markdown file.
    source = "\n" * (block.line - 1) + block.code
    exec(compile(source, str(block.path), "exec"), namespace)
    return namespace


API_CASES = python_cases(API)
README_CASES = python_cases(README)


@pytest.mark.parametrize("block", API_CASES)
def test_api_example_runs(block: Block, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    run_block(block)


@pytest.mark.parametrize("block", README_CASES)
def test_readme_example_runs(
    block: Block, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    try:
        run_block(block)
    except NameError as e:
        raise AssertionError(
            f"README.md line {block.line}: this python block is not self-contained ({e}); "
            "make it runnable or fence it as ```text"
        ) from e


def test_api_examples_assert_something() -> None:
    lazy = [b.line for b in (p.values[0] for p in API_CASES) if "assert " not in b.code]
    assert not lazy, f"docs/api.md: python blocks starting at lines {lazy} assert nothing"


def test_every_public_name_is_documented_with_an_example() -> None:
    text = API.read_text(encoding="utf-8")
    headings = "\n".join(
        m.group(2) for m in map(_HEADING.match, text.splitlines()) if m is not None
    )
    code = "\n".join(p.values[0].code for p in API_CASES)
    no_heading = [n for n in uvsopt.__all__ if f"`{n}`" not in headings]
    no_example = [n for n in uvsopt.__all__ if not re.search(rf"\buvsopt\.{n}\b", code)]
    assert not no_heading, f"docs/api.md has no heading naming {no_heading}"
    assert not no_example, f"no docs/api.md example uses uvsopt.<name> for {no_example}"


def test_block_parser_on_a_known_file(tmp_path: Path) -> None:
    doc = tmp_path / "doc.md"
    doc.write_text(
        "# Title\n\n```python\nx = 1\n```\n\n## `name` and more\n\n```text\nnot code\n```\n\n"
        "````python\n```\ninside\n```\n````\n\n### Again\n\n```py\ny = 2\n```\n",
        encoding="utf-8",
    )
    got = [(b.line, b.heading, b.lang, b.code) for b in blocks(doc)]
    assert got == [
        (4, "Title", "python", "x = 1\n"),
        (10, "`name` and more", "text", "not code\n"),
        (14, "`name` and more", "python", "```\ninside\n```\n"),
        (22, "Again", "py", "y = 2\n"),
    ]
    ids = [p.id for p in python_cases(doc)]
    assert ids == ["doc:title", "doc:name-and-more", "doc:again"]


# ------------------------------------------------------------------------ documented signatures

_SIGNATURE = re.compile(r"^\s*([A-Za-z_][\w.]*)\(")
# Where a documented name is looked up, in this order (uvsopt first: the public API).
_MODULES = ("uvsopt", "uvsopt.planning", "uvsopt.control.loop", "uvsopt.scenario")


def documented_signatures(path: Path) -> list[tuple[int, str, str]]:
    """``(line, dotted name, parameter text)`` of each ``name(...)`` opening a ```text line."""
    out = []
    for b in blocks(path):
        if b.lang != "text":
            continue
        lines = b.code.splitlines()
        i = 0
        while i < len(lines):
            m = _SIGNATURE.match(lines[i])
            if m is None:
                i += 1
                continue
            rest = "\n".join(lines[i:])
            depth, j = 1, m.end()
            while depth and j < len(rest):
                depth += {"(": 1, ")": -1}.get(rest[j], 0)
                j += 1
            out.append((b.line + i, m.group(1), rest[m.end() : j - 1]))
            i += rest[:j].count("\n") + 1
    return out


def _resolve(name: str) -> object | None:
    for module in _MODULES:
        obj: object = importlib.import_module(module)
        try:
            for part in name.split("."):
                obj = getattr(obj, part)
        except AttributeError:
            continue
        return obj
    return None


_NO_DEFAULT = object()
_ANY_DEFAULT = object()  # an expression such as GoalSettings(): only "has a default" is checked


def _parse_parameters(text: str) -> list[tuple[str, inspect._ParameterKind, object]]:
    args = ast.parse(f"def _({text}):\n    pass").body[0].args  # type: ignore[attr-defined]

    def default(node: ast.expr | None) -> object:
        if node is None:
            return _NO_DEFAULT
        try:
            return ast.literal_eval(node)
        except ValueError:
            return _ANY_DEFAULT

    P = inspect.Parameter
    positional = args.posonlyargs + args.args
    defaults = [None] * (len(positional) - len(args.defaults)) + list(args.defaults)
    out = [
        (a.arg, P.POSITIONAL_ONLY if a in args.posonlyargs else P.POSITIONAL_OR_KEYWORD,
         default(d))
        for a, d in zip(positional, defaults, strict=True)
    ]
    if args.vararg is not None:
        out.append((args.vararg.arg, P.VAR_POSITIONAL, _NO_DEFAULT))
    out += [(a.arg, P.KEYWORD_ONLY, default(d))
            for a, d in zip(args.kwonlyargs, args.kw_defaults, strict=True)]
    if args.kwarg is not None:
        out.append((args.kwarg.arg, P.VAR_KEYWORD, _NO_DEFAULT))
    return out


def _shown(p: inspect.Parameter) -> str:
    prefix = {p.VAR_POSITIONAL: "*", p.VAR_KEYWORD: "**"}.get(p.kind, "")
    default = "" if p.default is p.empty else f"={p.default!r}"
    return prefix + p.name + default


def _differences(documented: list, actual: inspect.Signature) -> list[str]:
    real = [p for p in actual.parameters.values() if p.name not in ("self", "cls")]
    if [(n, k) for n, k, _ in documented] != [(p.name, p.kind) for p in real]:
        return [
            f"the docs list ({', '.join(n for n, _, _ in documented)}) but the code has "
            f"({', '.join(map(_shown, real))}), keyword-only after *: "
            f"{[p.name for p in real if p.kind is p.KEYWORD_ONLY]}"
        ]
    problems = []
    for (name, _, doc), p in zip(documented, real, strict=True):
        has = p.default is not inspect.Parameter.empty
        if doc is _NO_DEFAULT and has:
            problems.append(f"{name} has the default {p.default!r} in the code, none in the docs")
        elif doc is not _NO_DEFAULT and not has:
            problems.append(f"{name} has no default in the code")
        elif doc is not _ANY_DEFAULT and has and doc != p.default:
            problems.append(f"{name}={doc!r} in the docs, {p.default!r} in the code")
    return problems


def test_documented_signatures_match_the_code() -> None:
    checked, problems = 0, []
    for line, name, text in documented_signatures(API):
        obj = _resolve(name)
        if obj is None or not callable(obj):
            continue
        try:
            documented = _parse_parameters(text)
        except SyntaxError as e:
            problems.append(f"docs/api.md:{line}: {name}(...) does not parse ({e.msg})")
            continue
        problems += [f"docs/api.md:{line}: {name}: {p}"
                     for p in _differences(documented, inspect.signature(obj))]
        checked += 1
    assert not problems, "\n".join(problems)
    assert checked >= 30, f"only {checked} documented signatures were found and checked"


def test_signature_check_on_known_answers() -> None:
    def f(a, b=1.0, *, c=(), d=None, **kw):  # noqa: ANN001, ANN003, ANN202
        return a

    sig = inspect.signature(f)
    assert _differences(_parse_parameters("a, b=1.0, *, c=(), d=None, **kw"), sig) == []
    assert _differences(_parse_parameters("a, b=2.0, *, c=(), d=X(), **kw"), sig) == [
        "b=2.0 in the docs, 1.0 in the code"
    ]
    assert _differences(_parse_parameters("a, b=1.0, c=(), d=None, **kw"), sig) != []
    assert _differences(_parse_parameters("a, b, *, c=(), d=None, **kw"), sig) == [
        "b has the default 1.0 in the code, none in the docs"
    ]


# ------------------------------------------------------------------------ the command line


def test_documented_command_line_matches_the_parser() -> None:
    from uvsopt.cli import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if a.choices and isinstance(a.choices, dict)]
    usage = [
        line.split("#")[0]
        for b in blocks(API)
        if b.lang in ("sh", "bash", "console")
        for line in b.code.splitlines()
        if line.startswith("uvsopt ") or line.startswith("    ")
    ]
    documented: dict[str, set[str]] = {}
    command = ""
    for line in usage:
        words = line.split()
        if line.startswith("uvsopt ") and len(words) > 1 and not words[1].startswith("-"):
            command = words[1]
        documented.setdefault(command, set()).update(re.findall(r"--[\w-]+", line))
    for name, subparser in sub.choices.items():
        options = {o for a in subparser._actions for o in a.option_strings if o.startswith("--")}
        options.discard("--help")
        assert name in documented, f"docs/api.md does not show `uvsopt {name}`"
        assert documented[name] == options, (
            f"`uvsopt {name}`: the docs show {sorted(documented[name])}, the parser has "
            f"{sorted(options)}"
        )


# ------------------------------------------------------------------------ links


@pytest.mark.parametrize("doc", [API, ROOT / "docs" / "index.md"], ids=lambda p: p.name)
def test_relative_links_and_images_resolve(doc: Path) -> None:
    targets = re.findall(r"\]\(([^)\s]+)\)", doc.read_text(encoding="utf-8"))
    local = [t.split("#")[0] for t in targets if not re.match(r"[a-z]+:", t) and t[0] != "#"]
    missing = [t for t in local if not (doc.parent / t).exists()]
    assert local and not missing, f"{doc.name} links to missing files: {missing}"
