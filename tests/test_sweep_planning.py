"""benchmarks/sweep_planning.py: the seeds done so far are kept on disk while a sweep runs."""

import json
from pathlib import Path

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def test_a_sweep_writes_each_finished_seed_to_its_partial_file(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(BENCH))
    import sweep_planning

    seen: list[dict] = []
    partial = tmp_path / "x.partial.json"

    def fake_run_seed(scenario, overrides, seed):
        # What is on disk when this seed starts: every earlier seed, nothing more.
        seen.append(json.loads(partial.read_text()) if partial.exists() else {})
        return {"status": "converged", "success": seed % 2 == 0, "seed": seed}

    monkeypatch.setattr(sweep_planning, "run_seed", fake_run_seed)
    out = sweep_planning.sweep("planning_wam4", [], [5, 6, 7], jobs=1, partial=partial)
    assert list(out) == [5, 6, 7] and out[7]["success"] is False
    assert [sorted(int(k) for k in s) for s in seen] == [[], [5], [5, 6]]
    assert sorted(int(k) for k in json.loads(partial.read_text())) == [5, 6, 7]
