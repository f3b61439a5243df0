"""The release artefacts: sdist and wheel build, pass ``twine check``, and work when installed.

The wheel is installed (not editable) into a fresh virtual environment whose site-packages
sees the test environment's dependencies but not its uvsopt, and the ``uvsopt`` command runs
from an unrelated folder: the shipped scenarios and robot models must come from the wheel.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import site
import subprocess
import sys
import tarfile
import tomllib
import zipfile
from pathlib import Path

import pytest

import uvsopt

ROOT = Path(__file__).resolve().parents[1]
_SKIP_COPY = shutil.ignore_patterns(".venv", ".git", "runs", "build", "dist", "*.egg-info",
                                    "__pycache__", ".*_cache", ".hypothesis", "site")


def _shipped(kind: str, suffix: str) -> list[str]:
    return sorted(p.name for p in (ROOT / kind).glob(f"*{suffix}"))


def _clean_env() -> dict[str, str]:
    """The environment without anything that points Python at a source tree."""
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}


@pytest.fixture(scope="module")
def artefacts(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(sdist, wheel) built by ``python -m build`` from a copy of the source tree."""
    base = tmp_path_factory.mktemp("release")
    src, dist = base / "src", base / "dist"
    shutil.copytree(ROOT, src, ignore=_SKIP_COPY)
    # --no-isolation: the build back end comes from the dev extras, no download needed
    subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(dist),
                    str(src)], check=True, capture_output=True, env=_clean_env(), timeout=300)
    (sdist,) = dist.glob("*.tar.gz")
    (wheel,) = dist.glob("*.whl")
    return sdist, wheel


@pytest.fixture(scope="module")
def venv(artefacts: tuple[Path, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A virtual environment with the wheel installed and the dependencies borrowed."""
    env_dir = tmp_path_factory.mktemp("venv") / "env"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env_dir)], check=True,
                   timeout=120)
    python = env_dir / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install",
                    "--quiet", "--no-deps", "--no-index", str(artefacts[1])], check=True,
                   env=_clean_env(), timeout=300)
    # Only now (pip must not see another uvsopt) borrow the dependencies: the test
    # environment's site-packages on the path, and its .pth hooks (cmeel's, which puts
    # Pinocchio on the path) -- except the editable install of the source tree.
    purelib = subprocess.run([str(python), "-c", "import sysconfig; "
                              "print(sysconfig.get_paths()['purelib'])"], check=True,
                             capture_output=True, text=True).stdout.strip()
    target = Path(purelib)
    lines = list(site.getsitepackages())
    (target / "00_borrowed_site_packages.pth").write_text("\n".join(lines) + "\n")
    for parent in map(Path, lines):
        for pth in parent.glob("*.pth"):
            if "uvsopt" not in pth.name:
                shutil.copy(pth, target / pth.name)
    return env_dir


def _run(venv: Path, cwd: Path, *argv: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([str(venv / "bin" / argv[0]), *argv[1:]], cwd=cwd, env=_clean_env(),
                          capture_output=True, text=True, timeout=timeout)


def test_both_artefacts_pass_twine_check(artefacts: tuple[Path, Path]) -> None:
    done = subprocess.run([sys.executable, "-m", "twine", "check", "--strict",
                           *map(str, artefacts)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.count("PASSED") == 2


def test_the_wheel_carries_every_module_model_and_scenario(artefacts: tuple[Path, Path]) -> None:
    names = set(zipfile.ZipFile(artefacts[1]).namelist())
    modules = {p.relative_to(ROOT).as_posix() for p in (ROOT / "uvsopt").rglob("*.py")}
    assert modules <= names, f"not in the wheel: {sorted(modules - names)}"
    assert "uvsopt/py.typed" in names
    for kind, suffix in (("models", ".urdf"), ("scenarios", ".toml")):
        expected = {f"uvsopt/data/{kind}/{n}" for n in _shipped(kind, suffix)}
        assert expected and expected <= names, sorted(expected - names)
    (meta,) = [n for n in names if n.endswith(".dist-info/METADATA")]
    text = zipfile.ZipFile(artefacts[1]).read(meta).decode()
    assert f"Version: {uvsopt.__version__}" in text


def test_the_sdist_keeps_the_repository_layout(artefacts: tuple[Path, Path]) -> None:
    with tarfile.open(artefacts[0]) as tar:
        names = {n.split("/", 1)[1] for n in tar.getnames() if "/" in n}
    for kind, suffix in (("models", ".urdf"), ("scenarios", ".toml")):
        assert {f"{kind}/{n}" for n in _shipped(kind, suffix)} <= names
    assert {"CHANGELOG.md", "mkdocs.yml", "docs/index.md", "tests/test_packaging.py"} <= names


def test_every_subpackage_is_declared_for_the_wheel() -> None:
    declared = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
                   ["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts)
             for p in (ROOT / "uvsopt").rglob("__init__.py")}
    assert found <= declared, f"add to [tool.setuptools] packages: {sorted(found - declared)}"


def test_the_installed_wheel_works_outside_any_checkout(venv: Path, tmp_path: Path) -> None:
    where = _run(venv, tmp_path, "python", "-c",
                 "import uvsopt; from uvsopt.resources import shipped_dir; "
                 "print(uvsopt.__file__, shipped_dir('models'), shipped_dir('scenarios'))")
    assert where.returncode == 0, where.stderr
    paths = [Path(p) for p in where.stdout.split()]
    assert all(p.is_relative_to(venv) for p in paths), where.stdout

    version = _run(venv, tmp_path, "uvsopt", "--version")
    assert version.stdout.strip() == f"uvsopt {uvsopt.__version__}"

    listed = _run(venv, tmp_path, "uvsopt", "list")
    assert listed.returncode == 0, listed.stderr
    names = [line.split()[0] for line in listed.stdout.splitlines()]
    assert names == [n.removesuffix(".toml") for n in _shipped("scenarios", ".toml")]

    for argv in (["broyden_wam4"], ["occlusion_demo"]):  # a servo and the flagship planning
        out = tmp_path / argv[0]
        done = _run(venv, tmp_path, "uvsopt", "run", *argv, "--out", str(out))
        assert done.returncode == 0, done.stderr[-2000:]
        assert json.loads(done.stdout.splitlines()[0])["success"] is True, done.stdout
        metrics = json.loads((out / "metrics.json").read_text())
        assert metrics["success"] is True and metrics["scenario"] == argv[0]
    assert not any(tmp_path.glob("runs"))  # everything went where --out said


def test_the_readme_example_runs_against_the_installed_wheel(venv: Path, tmp_path: Path) -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"^```python\n(.*?)^```", readme, flags=re.M | re.S)
    assert blocks, "README.md has no python example"
    for i, code in enumerate(blocks):
        script = tmp_path / f"readme_{i}.py"
        script.write_text(code)
        done = _run(venv, tmp_path, "python", str(script))
        assert done.returncode == 0, done.stderr[-2000:]
