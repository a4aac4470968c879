"""The command line a new user meets: --version, help with defaults and examples, `python -m
sim`, progress with an ETA (the shared bar, the studies' cost-weighted ETA, the run's phases
up to and including the write phase)."""

import io
import subprocess
import sys

import pytest

from sim import cli
from sim.outputs.outdir import tool_version
from sim.progress import Bar, fmt_duration
from sim.studies.engine import Progress, Trial, _kinds_first
from sim.testbed.progress import Progress as PhaseProgress


@pytest.mark.slow
def test_version_and_module_entry_point():
    out = subprocess.run([sys.executable, "-m", "sim", "--version"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip().startswith(f"testbed {tool_version()} ")


@pytest.mark.parametrize("argv, says", [
    ([], ["examples:", "testbed run my_shelf.toml", "--version"]),
    (["run"], ["examples:", "--pose-source {slam,gt}", "(default)"]),
    (["regress"], ["(default: benchmarks/baseline/regression.json)"]),
    (["campaign"], ["(default out/campaign)", "(default: slam)", "examples:"]),
    (["study"], ["examples:", "--scenario FILE|NAME", "(default: 2)", "(default: 0)"]),
])
def test_help_shows_defaults_and_examples(argv, says, capsys):
    try:
        code = cli.main([*argv, "-h"])  # a delegated command returns its status
    except SystemExit as exc:  # argparse's own help exits
        code = exc.code
    assert code == 0
    text = " ".join(capsys.readouterr().out.split())  # as one line: wrapping aside
    for s in says:
        assert s in text, (s, text)
    assert "(default: None)" not in text and "(default: False)" not in text


def test_bar_counts_and_eta():
    s = io.StringIO()
    bar = Bar("x", 10, "steps", stream=s, every_s=0.0)
    bar.update(4, eta_s=90.0)
    bar.update(10)
    lines = s.getvalue().splitlines()
    assert lines[0].startswith("[x] |") and "4/10 steps" in lines[0]
    assert "ETA 1m30s" in lines[0]
    assert "10/10 steps" in lines[1] and "ETA" not in lines[1]  # the end: no ETA
    assert [fmt_duration(v) for v in (None, 5.4, 65, 3 * 3600 + 120)] == ["?", "5s", "1m05s",
                                                                          "3h02m"]


def test_study_eta_weighs_trials_by_kind_and_cost():
    """Slow simulations first, many fast synthetic trials after: the ETA is the sum of each
    kind's cost left at that kind's measured seconds per cost, over the workers; a count-
    based rate would be off by the ratio of their costs."""
    heavy = [Trial({"i": i}, 0, cost=100.0, kind="testbed") for i in range(4)]
    light = [Trial({"j": j}, 0, cost=1.0, kind="synthetic") for j in range(200)]
    p = Progress("t", 204, enabled=False, todo=heavy + light, workers=2)
    assert p.eta_s() is None  # nothing timed yet
    p.update(1, heavy[0], elapsed_s=50.0)  # 0.5 s per unit of cost
    assert p.eta_s() == pytest.approx((300 * 0.5 + 200 * 0.5) / 2)  # light: heavy's rate
    p.update(1, light[0], elapsed_s=0.01)
    assert p.eta_s() == pytest.approx((300 * 0.5 + 199 * 0.01) / 2)
    todo = {f"k{i}": t for i, t in enumerate(heavy + light)}
    order = list(_kinds_first(todo).values())
    assert order[0] is heavy[0] and order[1] is light[0] and len(order) == len(todo)


def test_run_phases_show_an_eta_and_the_write_phase():
    s = io.StringIO()
    p = PhaseProgress(("reader", "write"), stream=s, every_s=0.0)
    with p.phase("reader") as update:
        p._phase_t0 -= 10.0  # as if 10 s into the phase
        update(0.25)
    with p.phase("write") as update:
        update(0.5)
    text = s.getvalue()
    assert "reader  25% ETA 30s" in text
    assert "100.0% write" in text
