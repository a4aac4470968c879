"""Study engine: resume without loss or re-runs, determinism, local/ray equality."""

import json
import re

import numpy as np
import pytest

from sim.studies.engine import EngineError, ResultStore, Trial, run_trials, trial_key

pytestmark = pytest.mark.slow  # seconds each: `make test-fast` leaves them out

FN = "sim.studies.demo:run_trial"


def _trials(n=6):
    return [Trial({"n": 200, "rho": 0.1 * (i % 3 + 1)}, seed=100 + i) for i in range(n)]


def _strip(records):
    """Canonical JSON of the deterministic part of records (NaN-safe)."""
    return [json.dumps({k: r[k] for k in ("key", "seed", "params", "result")}, sort_keys=True)
            for r in records]


def test_key_is_stable_and_order_free():
    a = trial_key(FN, {"a": 1, "b": 0.5}, 3)
    assert a == trial_key(FN, {"b": 0.5, "a": 1}, 3)
    assert a != trial_key(FN, {"a": 1, "b": 0.5}, 4)
    assert a != trial_key(FN, {"a": 1, "b": 0.50001}, 3)
    assert a != trial_key("sim.studies.demo:other", {"a": 1, "b": 0.5}, 3)
    assert re.fullmatch("[0-9a-f]{20}", a), a  # a file-name-safe key of fixed width


def test_resume_runs_only_missing_and_loses_nothing(tmp_path):
    path = tmp_path / "results.jsonl"
    trials = _trials(6)
    first = run_trials(FN, trials[:4], path, engine="inline", progress=False)
    assert first.n_run == 4 and first.n_cached == 0
    # A torn last line (killed mid-write) is dropped, not an error.
    with open(path, "a") as fh:
        fh.write('{"key": "dead')
    full = run_trials(FN, trials, path, engine="inline", progress=False)
    assert full.n_run == 2 and full.n_cached == 4
    assert set(full.keys_run) == {t.key(FN) for t in trials[4:]}
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert sorted(r["key"] for r in lines) == sorted(t.key(FN) for t in trials)
    again = run_trials(FN, trials, path, engine="inline", progress=False)
    assert again.n_run == 0 and _strip(again.records) == _strip(full.records)
    # Records of the interrupted run are the ones reused, byte for byte.
    assert _strip(full.records[:4]) == _strip(first.records)


def test_determinism_and_pool_equals_inline(tmp_path):
    trials = _trials(6)
    a = run_trials(FN, trials, tmp_path / "a.jsonl", engine="inline", progress=False)
    b = run_trials(FN, trials, tmp_path / "b.jsonl", engine="local", workers=2, progress=False)
    assert _strip(a.records) == _strip(b.records)
    # Physics check of the demo trial: |phase deviation| < asin(rho) for the two-ray model.
    for r in a.records:
        assert r["result"]["max_abs_rad"] < np.arcsin(r["params"]["rho"]) + 1e-12


def test_duplicates_run_once_and_bad_input(tmp_path):
    t = Trial({"n": 10, "rho": 0.5}, 1)
    st = run_trials(FN, [t, t], tmp_path / "r.jsonl", engine="inline", progress=False)
    assert st.n_run == 1 and len(st.records) == 2
    with pytest.raises(EngineError, match="engine"):
        run_trials(FN, [t], tmp_path / "r.jsonl", engine="mpi")
    with pytest.raises(EngineError, match="module:function"):
        run_trials("nope", [t], tmp_path / "r.jsonl")
    (tmp_path / "bad.jsonl").write_text("garbage\n{}\n")
    with pytest.raises(EngineError, match="line 1"):
        ResultStore(tmp_path / "bad.jsonl").load()


def test_sigkill_mid_study_then_resume(tmp_path):
    """A study process killed with SIGKILL loses nothing finished and re-runs nothing."""
    import os
    import signal
    import subprocess
    import sys
    import time

    path = tmp_path / "results.jsonl"
    code = (
        "from sim.studies.engine import Trial, run_trials\n"
        "t = [Trial({'n': 50, 'rho': 0.5, 'sleep_s': 0.05}, i) for i in range(40)]\n"
        f"run_trials({FN!r}, t, {str(path)!r}, engine='inline', progress=False)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code])
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if path.exists() and path.read_text().count("\n") >= 3:
                break
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    n_before = path.read_text().count("\n")
    assert 3 <= n_before < 40
    trials = [Trial({"n": 50, "rho": 0.5, "sleep_s": 0.05}, i) for i in range(40)]
    st = run_trials(FN, trials, path, engine="inline", progress=False)
    assert st.n_cached == n_before and st.n_run == 40 - n_before
    keys = [json.loads(x)["key"] for x in path.read_text().splitlines()]
    assert len(keys) == len(set(keys)) == 40
