"""Sweeps through executors: serial, process pool and Dask give the same numbers, in item order."""

from __future__ import annotations

import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import cloudpickle
import dask
import distributed
import numpy as np
import psutil
import pytest

from uvsopt._validation import as_rng
from uvsopt.errors import InputError, InputTypeError
from uvsopt.estimation.outliers import local_estimate
from uvsopt.sweep import map_trials, seeded_items

# --- trial functions (module level, so they pickle to worker processes) ---------------------


def numpy_trial(seed: int) -> np.ndarray:
    """A small pure-numpy computation whose result depends on every bit of its seed's stream."""
    rng = as_rng(seed)
    A = rng.normal(size=(6, 6))
    return np.linalg.svd(A @ A.T + np.eye(6), compute_uv=False)


def estimate_trial(seed: int) -> dict:
    """A real trial: robust local estimate on a seeded linear visual-motor map with outliers."""
    rng = np.random.default_rng(seed)
    n, m, k = 4, 4, 60
    J = rng.normal(size=(2 * m, n)) * 300.0
    q = rng.uniform(-1, 1, size=n)
    q_nb = q + rng.normal(size=(k, n)) * 0.02
    s0 = rng.uniform(100, 500, size=2 * m)
    s_nb = s0 + (q_nb - q) @ J.T + rng.normal(size=(k, 2 * m)) * 0.3
    bad = rng.random((k, m)) < 0.2  # 20 % offset outliers, point by point
    s_nb += np.repeat(bad, 2, axis=1) * 100.0
    s = s0.copy()
    s[2:4] += 100.0  # the query's second point is mis-tracked
    est = local_estimate(q, s, q_nb, s_nb, estimator="gm")
    return {"J": est.J, "J_true": J, "s": est.s, "s_true": s0,
            "outliers": est.outlier_points, "status": est.status}


def failing_trial(x: int) -> int:
    if x == 3:
        raise ValueError("trial three is broken")
    return x * x


def slow_first_trial(i: int) -> int:
    # Early items finish last, so completion order is the reverse of item order.
    time.sleep(0.05 * (3 - i) if i < 3 else 0.0)
    return i


# --- helpers ---------------------------------------------------------------------------------


def _same(a: list, b: list) -> bool:
    """Bit-identical lists of arrays or dicts of arrays."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if isinstance(x, dict):
            if x.keys() != y.keys() or not all(
                np.array_equal(x[k], y[k], equal_nan=x[k].dtype.kind == "f")
                if isinstance(x[k], np.ndarray) else x[k] == y[k]
                for k in x
            ):
                return False
        elif not np.array_equal(x, y):
            return False
    return True


def _children() -> set[int]:
    """Child processes, without multiprocessing's resource tracker (one per interpreter)."""
    out = set()
    for p in psutil.Process().children(recursive=True):
        try:
            if "resource_tracker" not in " ".join(p.cmdline()):
                out.add(p.pid)
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.fixture(scope="module")
def dask_client():
    """One small local Dask cluster for the tests that bring their own executor."""
    # The test module is not importable on the workers (pytest imports it by path): send its
    # functions by value.
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       memory_limit="1GiB", dashboard_address=None,
                                       host="127.0.0.1")
    client = distributed.Client(cluster, set_as_default=False)
    yield client
    client.close()
    cluster.close()
    cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


# --- seeded_items ----------------------------------------------------------------------------


def test_seeded_items_are_reproducible_distinct_and_prefix_stable():
    a = seeded_items(3, 20)
    assert a == seeded_items(3, 20)
    assert a[:7] == seeded_items(3, 7)
    assert len(set(a)) == 20
    assert all(type(x) is int and 0 <= x < 2**128 for x in a)
    assert not set(a) & set(seeded_items(4, 20))
    assert seeded_items(3, 0) == []


def test_seeded_items_give_independent_streams():
    draws = np.array([np.random.default_rng(s).normal(size=2000) for s in seeded_items(0, 8)])
    corr = np.corrcoef(draws)
    off = corr[~np.eye(8, dtype=bool)]
    # Independent N(0, 1) streams of 2000 draws: |r| ~ 1/sqrt(2000) = 0.022.
    assert np.abs(off).max() < 0.1
    assert as_rng(seeded_items(0, 1)[0]).normal() == np.random.default_rng(
        seeded_items(0, 1)[0]).normal()


def test_seeded_items_without_seed_draw_fresh_entropy():
    assert seeded_items(None, 3) != seeded_items(None, 3)


@pytest.mark.parametrize(
    ("seed", "n", "error", "match"),
    [
        (1.5, 3, InputTypeError, "seed"),
        (True, 3, InputTypeError, "seed"),
        ("0", 3, InputTypeError, "seed"),
        (-1, 3, InputError, "seed"),
        (0, -1, InputError, "n must be >= 0"),
        (0, 2.0, InputTypeError, "n must be an int"),
        (0, None, InputTypeError, "n must be an int"),
    ],
)
def test_seeded_items_bad_arguments(seed, n, error, match):
    with pytest.raises(error, match=match):
        seeded_items(seed, n)


# --- map_trials: same numbers everywhere -----------------------------------------------------


def test_serial_is_the_list_comprehension():
    items = seeded_items(11, 6)
    assert _same(map_trials(numpy_trial, items), [numpy_trial(s) for s in items])
    assert map_trials(abs, iter([-1, 2, -3])) == [1, 2, 3]  # any iterable, consumed once
    assert map_trials(abs, []) == []


def test_process_pool_equals_serial_on_numpy_and_real_trials():
    items = seeded_items(5, 8)
    assert _same(map_trials(numpy_trial, items, workers=2), map_trials(numpy_trial, items))
    serial = map_trials(estimate_trial, items[:4])
    pooled = map_trials(estimate_trial, items[:4], workers=2)
    assert _same(serial, pooled)
    for r in serial:  # the real sweep is a sweep of correct estimates, not of garbage
        assert r["status"] in ("ok", "max_iter")
        assert np.abs(r["J"] - r["J_true"]).max() < 0.05 * np.abs(r["J_true"]).max()
        assert r["outliers"].tolist() == [False, True, False, False]
        assert np.abs(r["s"] - r["s_true"]).max() < 3.0


def test_results_come_back_in_item_order():
    with ThreadPoolExecutor(4) as ex:
        assert map_trials(slow_first_trial, range(6), executor=ex) == list(range(6))
        ex.submit(int, 1).result()  # the caller's executor is left open


def test_local_dask_equals_process_pool_and_leaks_no_process():
    items = seeded_items(5, 8)
    before = _children()
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        on_dask = map_trials(numpy_trial, items, dask="local", workers=2)
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert _same(on_dask, map_trials(numpy_trial, items, workers=2))
    # Closing the cluster stops its worker processes; give them a moment to be reaped.
    deadline = time.monotonic() + 10
    while _children() - before and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _children() - before == set()


def test_dask_executor_real_sweep_equals_process_pool(dask_client):
    items = seeded_items(21, 6)
    on_dask = map_trials(estimate_trial, items, executor=dask_client.get_executor())
    assert _same(on_dask, map_trials(estimate_trial, items, workers=2))
    assert _same(on_dask, map_trials(estimate_trial, items))


# --- failures ----------------------------------------------------------------------------------


def _check_failure(excinfo):
    assert str(excinfo.value) == "trial three is broken"
    notes = getattr(excinfo.value, "__notes__", [])
    assert any("items[3]" in n and "item = 3" in n for n in notes), notes


def test_a_failing_trial_is_reraised_with_its_item_serial():
    calls = []

    def record(x):
        calls.append(x)
        return failing_trial(x)

    with pytest.raises(ValueError) as excinfo:
        map_trials(record, range(10))
    _check_failure(excinfo)
    assert calls == [0, 1, 2, 3]  # nothing after the failure runs


def test_a_failing_trial_is_reraised_with_its_item_process_pool():
    with pytest.raises(ValueError) as excinfo:
        map_trials(failing_trial, range(6), workers=2)
    _check_failure(excinfo)


def test_a_failing_trial_is_reraised_with_its_item_dask(dask_client):
    with pytest.raises(ValueError) as excinfo:
        map_trials(failing_trial, range(6), executor=dask_client.get_executor())
    _check_failure(excinfo)


def test_a_failure_cancels_the_trials_not_started():
    started = []
    gate = threading.Event()

    def trial(x):
        started.append(x)
        if x == 0:
            raise RuntimeError("first trial fails")
        gate.wait(2)
        return x

    with ThreadPoolExecutor(1) as ex:
        with pytest.raises(RuntimeError, match="first trial fails"):
            map_trials(trial, range(50), executor=ex)
        gate.set()
    assert len(started) < 50


# --- progress and arguments --------------------------------------------------------------------


def test_progress_bar_only_when_asked(capsys):
    map_trials(abs, range(5), progress=True, desc="my sweep")
    err = capsys.readouterr().err
    assert "my sweep" in err and "5/5" in err
    map_trials(abs, range(5))
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"fn": 3}, InputTypeError, "fn must be callable"),
        ({"executor": "pool"}, InputTypeError, "executor must be a concurrent.futures.Executor"),
        ({"workers": 0}, InputError, "workers must be >= 1"),
        ({"workers": 2.0}, InputTypeError, "workers must be an int"),
        ({"workers": True}, InputTypeError, "workers must be an int"),
        ({"dask": 8786}, InputTypeError, "dask must be 'local' or a scheduler address"),
        ({"dask": " "}, InputError, "dask must be 'local' or a scheduler address"),
        ({"dask": "tcp://127.0.0.1:8786", "workers": 4}, InputError, "has its own workers"),
        ({"executor": ThreadPoolExecutor(1), "workers": 2}, InputError, "at most one of"),
        ({"executor": ThreadPoolExecutor(1), "dask": "local"}, InputError, "at most one of"),
    ],
)
def test_bad_arguments_name_the_argument(kwargs, error, match):
    fn = kwargs.pop("fn", abs)
    try:
        with pytest.raises(error, match=match):
            map_trials(fn, [1, 2], **kwargs)
    finally:
        if "executor" in kwargs and hasattr(kwargs["executor"], "shutdown"):
            kwargs["executor"].shutdown()


def test_unreachable_dask_scheduler_is_an_input_error():
    with dask.config.set({"distributed.comm.timeouts.connect": "0.5s"}):
        with pytest.raises(InputError, match="cannot reach a Dask scheduler at 'tcp://127.0.0.1:9'"):
            map_trials(abs, [1], dask="tcp://127.0.0.1:9")
