"""No command loses data, through the command lines: `testbed run|simulate|slam|campaign|
study|policies|regress`, `python -m relock locate|import`, `python -m sim.policies.train_ppo`.

Refused before any work (exit 2, one line naming the path and what to do, nothing touched):
a non-empty folder that is not an earlier output of the command, '', the current folder, an
output that is or holds an input, a single-file output that is not of its kind. Safe: a
rerun keeps what the user put in the folder and drops only what the earlier run wrote;
--force keeps a foreign folder's files; SIGTERM and SIGKILL leave the previous complete run
and the next run sweeps the leftovers; the umask is honoured; identical runs give identical
files (report.json's "timing" and recording.rrd's ids apart: test_e2e.py).
"""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from relock import cli as relock_cli
from relock.demo import make_scene
from relock.io import write_read_table
from sim import cli
from sim.outputs import outdir
from sim.outputs.outdir import MARKER

ROOT = Path(__file__).resolve().parents[2]
#: a few seconds of driving at 25 cm/s along the default "S" route
SHORT = ["--set", "duration_s=8.0", "--set", "robot.speed_mps=0.25", "--no-progress"]
#: ground-truth poses, no recording: the quickest whole `testbed run`
QUICK_RUN = ["run", *SHORT, "--pose-source", "gt", "--no-recording"]


def tree(d: Path) -> dict[str, bytes | None]:
    """Every entry below `d`: relative path -> bytes (None for a folder)."""
    return {p.relative_to(d).as_posix(): None if p.is_dir() else p.read_bytes()
            for p in sorted(d.rglob("*"))}


def one_line_error(capsys, *must: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for m in must:
        assert m in err, (m, err)
    return err


def temporaries(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if outdir.TEMP_RE.match(p.name))


def assert_complete(d: Path, users: tuple[str, ...] = ("notes.txt",)) -> dict:
    """`d` is one whole run: its marker lists exactly the files there (no partial run),
    apart from the user's own `users`."""
    m = json.loads((d / MARKER).read_text())
    present = {r + ("/" if v is None else "") for r, v in tree(d).items()
               if r != MARKER and r not in users}
    assert present == set(m["files"]), present ^ set(m["files"])
    return m


def sub(args: list[str], **kw) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "sim.cli", *args], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, **kw)


@pytest.fixture
def foreign(tmp_path) -> Path:
    """A user's folder: not an output of any command."""
    d = tmp_path / "mine"
    d.mkdir()
    (d / "data.csv").write_text("precious\n")
    (d / "reads.csv").write_text("a file of a name testbed writes\n")
    return d


# ------------------------------------------------------------ refused before any work

FOREIGN_COMMANDS = {
    "run": lambda out: [*QUICK_RUN, "--out", out],
    "simulate": lambda out: ["simulate", *SHORT, "--out", out],
    "campaign": lambda out: ["campaign", "--only", "single_v", "--no-progress", "--out", out],
    "study": lambda out: ["study", "ci-threshold", "--quick", "--no-progress", "--out", out],
    "policies": lambda out: ["policies", "--scenario", "lab", "--seeds", "5", "--budget", "1",
                             "--policies", "straight", "--out", out],
}


@pytest.mark.parametrize("command", sorted(FOREIGN_COMMANDS))
def test_a_foreign_folder_is_refused_without_force(command, foreign, capsys):
    before = tree(foreign)
    assert cli.main(FOREIGN_COMMANDS[command](str(foreign))) == 2
    one_line_error(capsys, str(foreign), "--force", "new or empty folder")
    assert tree(foreign) == before and sorted(p.name for p in foreign.parent.iterdir()) == [
        "mine"]


@pytest.mark.parametrize("command", sorted(FOREIGN_COMMANDS))
@pytest.mark.parametrize("where", ["''", "."])
def test_the_current_folder_and_the_empty_path_are_refused(command, where, foreign,
                                                           monkeypatch, capsys):
    monkeypatch.chdir(foreign)
    before = tree(foreign)
    assert cli.main(FOREIGN_COMMANDS[command]("" if where == "''" else ".")) == 2
    one_line_error(capsys)
    assert tree(foreign) == before


def test_another_commands_output_is_refused(tmp_path, capsys):
    d = tmp_path / "sim"
    d.mkdir()
    (d / MARKER).write_text(outdir.marker_text("testbed simulate", ["reads.csv"]))
    (d / "reads.csv").write_text("t,tag\n")
    assert cli.main([*QUICK_RUN, "--out", str(d)]) == 2
    one_line_error(capsys, "earlier output of `testbed simulate`", "--force")


@pytest.mark.parametrize("force", [[], ["--force"]])
def test_an_output_that_is_or_holds_the_scenario_is_refused(tmp_path, force, capsys,
                                                            monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "exp").mkdir()
    scen = tmp_path / "exp" / "my.toml"
    scen.write_text("duration_s = 8.0\n")
    for out, msg in (("exp", "holds the input exp/my.toml"), ("exp/my.toml", "is the input")):
        for command in ("run", "simulate"):
            assert cli.main([command, "exp/my.toml", *SHORT, "--out", out, *force]) == 2
            one_line_error(capsys, msg)
    assert cli.main(["campaign", "--only", "exp/my.toml", "--out", "exp", *force]) == 2
    one_line_error(capsys, "holds the input")
    assert sorted(tree(tmp_path)) == ["exp", "exp/my.toml"]
    assert scen.read_text() == "duration_s = 8.0\n"


@pytest.fixture
def reads(tmp_path) -> Path:
    p = tmp_path / "reads.csv"
    write_read_table(p, make_scene(0, n_tags=2).table)
    return p


@pytest.mark.parametrize("force", [[], ["--force"]])
def test_relock_never_writes_over_its_input(tmp_path, reads, force, capsys):
    before = reads.read_bytes()
    (tmp_path / "hard.csv").hardlink_to(reads)
    (tmp_path / "soft.csv").symlink_to(reads)
    for out in (str(reads), os.path.join(str(tmp_path), ".", "reads.csv"),
                str(tmp_path / "hard.csv"), str(tmp_path / "soft.csv")):
        assert relock_cli.main(["locate", str(reads), "--out", out, *force]) == 2
        one_line_error(capsys, "is the input")
    log, traj, mounts = (tmp_path / n for n in ("log.csv", "base.tum", "mounts.json"))
    for p in (log, traj, mounts):
        p.write_text(f"the user's {p.name}\n")
    for out in (log, traj, mounts):
        assert relock_cli.main(["import", str(log), "--trajectory", str(traj), "--mounts",
                                str(mounts), "--out", str(out), *force]) == 2
        one_line_error(capsys, "is the input")
        assert out.read_text() == f"the user's {out.name}\n"
    assert reads.read_bytes() == before
    assert relock_cli.main(["locate", str(reads), "--out", ""]) == 2
    one_line_error(capsys, "give a file name")


def test_relock_replaces_only_a_table_of_its_kind(tmp_path, reads, capsys):
    notes = tmp_path / "notes.csv"
    notes.write_text("my,own\n1,2\n")
    assert relock_cli.main(["locate", str(reads), "--out", str(notes)]) == 2
    one_line_error(capsys, "exists and is not an estimates table", "--force")
    assert notes.read_text() == "my,own\n1,2\n"
    # a read table is not an estimates table either
    other = tmp_path / "other_reads.csv"
    other.write_bytes(reads.read_bytes())
    assert relock_cli.main(["locate", str(reads), "--out", str(other)]) == 2
    one_line_error(capsys, "is not an estimates table")
    est = tmp_path / "est.csv"
    assert relock_cli.main(["locate", str(reads), "--out", str(est)]) == 0
    assert relock_cli.main(["locate", str(reads), "--out", str(est)]) == 0  # an earlier one
    assert relock_cli.main(["locate", str(reads), "--out", str(notes), "--force"]) == 0
    assert notes.read_text().startswith("tag,antenna,x,y,z")
    assert temporaries(tmp_path) == []


def test_train_ppo_and_regress_check_their_files_before_any_work(tmp_path, capsys):
    from sim.policies.train_ppo import main as train_main

    notes = tmp_path / "notes.zip"
    notes.write_text("not a model")
    t0 = time.perf_counter()
    assert train_main(["--minutes", "5", "--out", str(notes)]) == 2
    one_line_error(capsys, "is not a stable-baselines3 model", "--force")
    (tmp_path / "new.meta.json").write_text("{\"mine\": 1}")
    assert train_main(["--minutes", "5", "--out", str(tmp_path / "new.zip")]) == 2
    one_line_error(capsys, "sidecar", "--force")
    base = tmp_path / "baseline.json"
    base.write_text("{\"my\": \"numbers\"}")
    assert cli.main(["regress", "--update", "--baseline", str(base), "--no-progress"]) == 2
    one_line_error(capsys, "is not a regression baseline", "--force")
    assert time.perf_counter() - t0 < 30  # refused up front, not after minutes of work
    assert notes.read_text() == "not a model" and base.read_text() == "{\"my\": \"numbers\"}"


def test_slam_does_not_overwrite_slam_files_it_did_not_write(tmp_path, capsys):
    d = tmp_path / "theirs"
    d.mkdir()
    for name in ("scans.npz", "odometry.tum", "map.pgm"):
        (d / name).write_text(f"the user's {name}")
    before = tree(d)
    assert cli.main(["slam", str(d)]) == 2
    one_line_error(capsys, str(d), "--force")
    assert tree(d) == before


# ------------------------------------------------------------ reruns keep what is not ours

@pytest.mark.slow
def test_a_rerun_keeps_the_users_files(tmp_path, capsys):
    d = tmp_path / "sim"
    assert cli.main(["simulate", *SHORT, "--out", str(d)]) == 0
    m1 = assert_complete(d)
    (d / "notes.txt").write_text("my notes")
    (d / "plots").mkdir()
    (d / "plots" / "mine.png").write_bytes(b"\x89PNG mine")
    assert cli.main(["simulate", *SHORT, "--set", "seed=7", "--out", str(d)]) == 0
    t = tree(d)
    assert t["notes.txt"] == b"my notes" and t["plots/mine.png"] == b"\x89PNG mine"
    assert b"seed = 7" in t["scenario.toml"]
    assert json.loads(t[MARKER])["files"] == m1["files"]  # the user's files are not ours
    assert temporaries(tmp_path) == []


@pytest.mark.slow
def test_a_rerun_drops_only_what_the_earlier_run_wrote(tmp_path, capsys):
    """Run 1 without the recording; the user adds their own `recording.rrd`: run 2 (with the
    recording) is refused at the end and run 1 is left whole; with --force run 2 replaces
    that file; run 3 without the recording drops it (now ours) and keeps the notes."""
    d = tmp_path / "run"
    assert cli.main([*QUICK_RUN, "--out", str(d)]) == 0
    (d / "recording.rrd").write_bytes(b"the user's recording")
    (d / "notes.txt").write_text("notes")
    run1 = tree(d)
    with_rec = ["run", *SHORT, "--pose-source", "gt", "--out", str(d)]
    assert cli.main(with_rec) == 2
    one_line_error(capsys, "recording.rrd was not written by an earlier", "--force")
    assert tree(d) == run1 and temporaries(tmp_path) == []
    assert cli.main([*with_rec, "--force"]) == 0
    assert (d / "recording.rrd").read_bytes()[:4] == b"RRF2"
    assert "recording.rrd" in json.loads((d / MARKER).read_text())["files"]
    assert cli.main([*QUICK_RUN, "--out", str(d)]) == 0
    assert not (d / "recording.rrd").exists() and (d / "notes.txt").read_text() == "notes"


@pytest.mark.slow
def test_force_on_a_foreign_folder_keeps_its_files(foreign, capsys):
    assert cli.main(["simulate", *SHORT, "--out", str(foreign), "--force"]) == 0
    t = tree(foreign)
    assert t["data.csv"] == b"precious\n"
    assert t["reads.csv"].startswith(b"t,tag,antenna")  # documented: same name, replaced
    assert "data.csv" not in json.loads(t[MARKER])["files"]


@pytest.mark.slow
def test_campaign_names_never_leave_out(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "evil.toml").write_text('name = "../../escape"\n')
    (tmp_path / "abs.toml").write_text(f'name = "{tmp_path / "abs_target"}"\n')
    (tmp_path / "dup.toml").write_text('name = "single_v"\n')
    assert cli.main(["campaign", "--only", "evil.toml", "--only", "abs.toml", "--only",
                     "single_v", "--only", "dup.toml", *SHORT, "--pose-source", "gt",
                     "--no-recording", "--out", "c"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["abs.toml", "c", "dup.toml",
                                                          "evil.toml"]
    assert not (tmp_path.parent / "escape").exists()
    dirs = sorted(p.name for p in (tmp_path / "c").iterdir() if p.is_dir())
    assert len(dirs) == 4 and "single_v" in dirs and "single_v-2" in dirs
    assert all("/" not in n and not n.startswith(".") for n in dirs)
    assert_complete(tmp_path / "c")


@pytest.mark.slow
def test_slam_is_all_or_nothing(tmp_path, capsys):
    d = tmp_path / "sim"
    assert cli.main(["simulate", *SHORT, "--out", str(d)]) == 0
    (d / "notes.txt").write_text("notes")
    gt = (d / "trajectory_gt.tum").read_bytes()
    (d / "trajectory_gt.tum").write_text("not a trajectory\n")
    before = tree(d)
    assert cli.main(["slam", str(d)]) == 2  # fails after SLAM ran: nothing was written
    one_line_error(capsys, "trajectory_gt.tum")
    assert tree(d) == before and temporaries(tmp_path) == []
    (d / "trajectory_gt.tum").write_bytes(gt)
    before = tree(d)
    assert cli.main(["slam", str(d)]) == 0
    after = tree(d)
    assert all(after[k] == v for k, v in before.items() if k != MARKER)  # all kept
    m = json.loads(after[MARKER])
    assert m["command"] == "testbed simulate"
    assert {"trajectory_est.tum", "map.pgm", "map.yaml", "map.ply", "slam_config.json",
            "reads.csv"} <= set(m["files"]) and "notes.txt" not in m["files"]
    # a new simulation drops the SLAM files (they were ours) and keeps the notes
    assert cli.main(["simulate", *SHORT, "--out", str(d)]) == 0
    assert not (d / "map.pgm").exists() and (d / "notes.txt").read_text() == "notes"


# ------------------------------------------------------------ signals, sweeping, umask

def _wait_for_temporary(proc: subprocess.Popen, parent: Path, timeout_s: float = 120) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end and proc.poll() is None:
        if any(n.startswith(f".run.tmp-{proc.pid}-") for n in os.listdir(parent)):
            return True
        time.sleep(0.005)
    return False


@pytest.mark.slow
def test_sigterm_mid_write_leaves_no_temporary_and_the_previous_run(tmp_path):
    d = tmp_path / "run"
    assert cli.main([*QUICK_RUN, "--set", "seed=1", "--out", str(d)]) == 0
    (d / "notes.txt").write_text("notes")
    before = tree(d)
    proc = sub([*QUICK_RUN, "--set", "seed=2", "--out", str(d)])
    assert _wait_for_temporary(proc, tmp_path), "the run never started writing"
    time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == outdir.EXIT_TERMINATED, err
    assert err.strip().splitlines()[-1] == "testbed run: terminated"
    assert temporaries(tmp_path) == [] and tree(d) == before


@pytest.mark.slow
def test_sigkill_at_any_moment_leaves_no_run_or_a_whole_one_and_is_swept(tmp_path):
    """kill -9 at moments spread over a run (and just as it starts writing), first into a
    new folder, then over an earlier run: afterwards the folder is absent or a whole run
    (seed 1: the previous one, or seed 2 when the kill came after the swap); the next
    command writing beside it removes the dead process's temporaries."""
    d = tmp_path / "run"
    t0 = time.perf_counter()
    assert cli.main([*QUICK_RUN, "--set", "seed=1", "--out", str(tmp_path / "timing")]) == 0
    wall = time.perf_counter() - t0 + 1.0  # + the subprocess's start-up
    seen: set[str] = set()
    for first in (True, False):
        if not first:
            assert cli.main([*QUICK_RUN, "--set", "seed=1", "--out", str(d)]) == 0
            (d / "notes.txt").write_text("notes")
        for k, frac in enumerate((None, 0.2, 0.5, 0.8, 0.95)):
            proc = sub([*QUICK_RUN, "--set", "seed=2", "--out", str(d)])
            if frac is None:
                _wait_for_temporary(proc, tmp_path)
            else:
                time.sleep(frac * wall)
            proc.kill()
            proc.wait()
            if not d.exists():
                assert first, "the previous run was lost"
                seen.add("absent")
            else:
                m = assert_complete(d)
                seed = b"seed = 2" in (d / "scenario.toml").read_bytes()
                seen.add("new" if seed else "previous")
                assert seed or not first
                if not first:
                    assert (d / "notes.txt").read_text() == "notes"
                if first and seed and k < 4:  # the new run is in place: start over
                    shutil.rmtree(d)
                assert m["command"] == "testbed run"
            # the next command writing beside it sweeps the dead temporaries
            assert cli.main(["simulate", *SHORT, "--out", str(tmp_path / f"next{k}")]) == 0
            assert temporaries(tmp_path) == []
    assert "previous" in seen and "absent" in seen, seen


@pytest.mark.slow
def test_a_stale_temporary_of_a_dead_process_is_swept(tmp_path, reads):
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    stale = [tmp_path / f".run.tmp-{p.pid}-abcdefgh",
             tmp_path / f".est.csv.tmp-{p.pid}-0a1b2c3d.csv"]
    stale[0].mkdir()
    (stale[0] / "reads.csv").write_text("partial")
    stale[1].write_text("partial")
    keep = tmp_path / ".run.tmp-notours"
    keep.mkdir()
    assert relock_cli.main(["locate", str(reads), "--out", str(tmp_path / "est.csv")]) == 0
    assert not stale[1].exists() and stale[0].exists()  # relock sweeps files only
    assert cli.main(["simulate", *SHORT, "--out", str(tmp_path / "run")]) == 0
    assert not stale[0].exists() and keep.exists()


@pytest.mark.slow
def test_outputs_follow_the_umask(tmp_path, reads):
    old = os.umask(0o027)
    try:
        assert cli.main(["simulate", *SHORT, "--out", str(tmp_path / "sim")]) == 0
        assert relock_cli.main(["locate", str(reads), "--out", str(tmp_path / "e.parquet")]) == 0
    finally:
        os.umask(old)
    d = tmp_path / "sim"
    assert d.stat().st_mode & 0o777 == 0o750
    modes = {p.name: p.stat().st_mode & 0o777 for p in d.iterdir()}
    assert set(modes.values()) == {0o640}, modes
    assert (tmp_path / "e.parquet").stat().st_mode & 0o777 == 0o640


@pytest.mark.slow
def test_identical_simulations_and_policy_runs_give_identical_files(tmp_path):
    from sim.outputs.recording import decoded_content

    for k in (1, 2):
        assert cli.main(["simulate", *SHORT, "--out", str(tmp_path / f"s{k}")]) == 0
        assert cli.main(["policies", "--scenario", "lab", "--seeds", "5", "--budget", "2",
                         "--policies", "straight", "--out", str(tmp_path / f"p{k}")]) == 0
    assert tree(tmp_path / "s1") == tree(tmp_path / "s2")
    a, b = tree(tmp_path / "p1"), tree(tmp_path / "p2")
    assert sorted(a) == sorted(b)
    for name in a:
        if name == "policies.json":
            ja, jb = json.loads(a[name]), json.loads(b[name])
            ja.pop("timing"), jb.pop("timing")
            assert ja == jb
        elif name == "policies.rrd":
            assert decoded_content(tmp_path / "p1" / name) == decoded_content(
                tmp_path / "p2" / name)
        else:
            assert a[name] == b[name], name
    assert np.isfinite(json.loads(a["policies.json"])["timing"]["episode_wall_s"]).all()
