"""The command line as a Unix tool: a quiet closed pipe, a lazy start, options refused up front."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

import uvsopt
from uvsopt.cli import main
from uvsopt.scenario import list_scenarios

_ENTRY = "import sys; from uvsopt.cli import main; sys.exit(main(sys.argv[1:]))"
_ROOT = Path(__file__).resolve().parents[1]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(_ROOT), env.get("PYTHONPATH", "")])
    return env


def test_a_closed_pipe_ends_quietly() -> None:
    # The reader is gone before the first line is written (as after `| head -3` has its lines),
    # so every write fails: a deterministic broken pipe, whatever the pipe's buffer size.
    read_end, write_end = os.pipe()
    os.close(read_end)
    try:
        done = subprocess.run([sys.executable, "-c", _ENTRY, "list"], stdout=write_end,
                              stderr=subprocess.PIPE, text=True, env=_env(), timeout=60)
    finally:
        os.close(write_end)
    assert done.stderr == ""
    assert done.returncode == 141  # 128 + SIGPIPE, what a shell reports for `cmd | head`


def test_list_through_head_prints_the_first_lines_and_no_traceback() -> None:
    cmd = f"{sys.executable} -c '{_ENTRY}' list | head -3"
    done = subprocess.run(["sh", "-c", cmd], capture_output=True, text=True, env=_env(),
                          timeout=60)
    assert [line.split()[0] for line in done.stdout.splitlines()] == list_scenarios()[:3]
    assert "Traceback" not in done.stderr and "BrokenPipeError" not in done.stderr


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["list"]])
def test_help_version_and_list_import_nothing_numerical(argv: list[str]) -> None:
    probe = (f"import sys; from uvsopt.cli import main\n"
             f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass\n"
             f"heavy = sorted({{m.split('.')[0] for m in sys.modules}} & "
             f"{{'numpy', 'scipy', 'casadi', 'ompl', 'pinocchio', 'cv2', 'meshcat'}})\n"
             f"print('HEAVY', heavy, file=sys.stderr)")
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          env=_env(), timeout=60)
    assert "HEAVY []" in done.stderr, done.stderr


def test_version_prints_the_package_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"uvsopt {uvsopt.__version__}"


def test_list_names_every_shipped_scenario_with_its_description(
        capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in lines] == list_scenarios()
    assert all(len(line.split()) > 1 for line in lines)  # every one has a description


@pytest.mark.parametrize(("scenario", "why"), [
    ("jacobian_vs_k", "kind 'jacobian'"),
    ("fault_campaign", "kind 'fault_campaign'"),
    ("trifocal_orb", "static ORB estimate"),
])
def test_replay_is_refused_before_running_when_there_is_no_trajectory(
        scenario: str, why: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["run", scenario, "--out", str(out), "--replay"]) == 2
    err = capsys.readouterr().err
    assert f"--replay: scenario {scenario!r}" in err and why in err and "no trajectory" in err
    assert not out.exists()  # refused before anything ran


def test_view_is_a_deprecated_alias_of_replay(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["run", "jacobian_vs_k", "--out", str(out), "--view"]) == 2
    err = capsys.readouterr().err
    assert "--view is deprecated" in err and "--replay" in err
    assert "no trajectory" in err and not out.exists()


@pytest.mark.parametrize(("scenario", "runner"), [
    ("broyden_wam4", "uvsopt.runners.servo"),
    ("planning_wam4", "uvsopt.runners.planning"),
    ("trifocal_t1", "uvsopt.runners.trifocal"),
])
@pytest.mark.parametrize("option", [["--workers", "2"], ["--dask", "local"]])
def test_parallel_options_are_refused_by_single_trial_runners(
        scenario: str, runner: str, option: list[str], tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["run", scenario, "--out", str(out), *option]) == 2
    err = capsys.readouterr().err
    assert "--workers/--dask" in err and runner in err and scenario in err
    assert not out.exists()


def test_one_worker_is_not_a_parallel_request(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["run", "broyden_wam4", "--out", str(out), "--workers", "1"]) == 0
    assert '"success": true' in capsys.readouterr().out


def test_replay_shows_the_finished_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                       capsys: pytest.CaptureFixture[str]) -> None:
    import uvsopt.viz.replay as viz
    from uvsopt.viz.meshcat import Viewer

    real_replay, shown = viz.replay, []

    def recording_replay(run_dir: Path, **kwargs: Any) -> Viewer:
        viewer = real_replay(run_dir, **kwargs)
        shown.append((Path(run_dir), kwargs, viewer.static_html()))
        return viewer

    monkeypatch.setattr(viz, "replay", recording_replay)
    monkeypatch.setattr(sys, "stdin", open(os.devnull))  # not a terminal: do not block
    out = tmp_path / "run"
    assert main(["run", "broyden_wam4", "--out", str(out), "--replay"]) == 0
    assert '"success": true' in capsys.readouterr().out
    assert len(shown) == 1
    run_dir, kwargs, html = shown[0]
    assert run_dir == out and kwargs == {"block": False}
    assert (out / "trajectory.npz").is_file() and "MeshCat.Viewer" in html
