"""`sim.outputs.outdir`, the one output-folder mechanism: markers, what a replacement keeps, the
atomic swap and its fallback, the sweep of dead temporaries, the umask, and the guards.

The commands' own behaviour (through their command lines) is in tests/e2e/test_outputs.py.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sim.outputs import outdir, tempfiles
from sim.outputs.outdir import MARKER, OutputDir, OutputError

CMD = "testbed unit"


def dead_pid() -> int:
    """The PID of a process that has finished (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def listing(d: Path) -> dict[str, str]:
    """Every file below `d` (relative path -> content), folders as '<dir>'."""
    out = {}
    for p in sorted(d.rglob("*")):
        r = p.relative_to(d).as_posix()
        out[r] = "<dir>" if p.is_dir() and not p.is_symlink() else (
            "-> " + os.readlink(p) if p.is_symlink() else p.read_text())
    return out


def write_run(out: Path, files: dict[str, str], command: str = CMD, **kw) -> None:
    with OutputDir(out, command, **kw).staged() as d:
        for name, text in files.items():
            (d / name).parent.mkdir(parents=True, exist_ok=True)
            (d / name).write_text(text)


def test_new_run_has_a_marker_listing_what_it_wrote(tmp_path):
    out = tmp_path / "a" / "b" / "run"  # parents are created
    write_run(out, {"x.csv": "1", "sub/y.txt": "2"})
    m = json.loads((out / MARKER).read_text())
    assert m["command"] == CMD and m["schema"] == outdir.MARKER_SCHEMA
    assert m["files"] == ["sub/", "sub/y.txt", "x.csv"]
    assert set(m) == {"schema", "command", "version", "files"}  # no time, no PID
    assert sorted(p.name for p in out.parent.iterdir()) == ["run"]  # no temporaries


def test_rerun_drops_only_what_the_marker_lists(tmp_path):
    out = tmp_path / "run"
    write_run(out, {"x.csv": "old", "gone.png": "old", "sub/y.txt": "old"})
    (out / "notes.txt").write_text("mine")
    (out / "sub" / "mine.txt").write_text("mine too")
    (out / "folder").mkdir()
    (out / "folder" / "deep.txt").write_text("deep")
    (out / "link").symlink_to("notes.txt")
    ino = (out / "notes.txt").stat().st_ino
    write_run(out, {"x.csv": "new", "sub/y.txt": "new"})
    assert listing(out) == {
        MARKER: (out / MARKER).read_text(), "folder": "<dir>", "folder/deep.txt": "deep",
        "link": "-> notes.txt", "notes.txt": "mine", "sub": "<dir>", "sub/mine.txt": "mine too",
        "sub/y.txt": "new", "x.csv": "new",
    }
    assert (out / "notes.txt").stat().st_ino == ino  # carried over as a hard link
    assert json.loads((out / MARKER).read_text())["files"] == ["sub/", "sub/y.txt", "x.csv"]


def test_user_files_in_a_folder_the_new_run_does_not_write_survive(tmp_path):
    out = tmp_path / "run"
    write_run(out, {"rep_a/x": "1", "rep_b/x": "1"})
    (out / "rep_b" / "notes").write_text("keep")
    write_run(out, {"rep_a/x": "2"})
    assert listing(out)["rep_b/notes"] == "keep" and not (out / "rep_b" / "x").exists()


def test_a_collision_with_a_user_file_is_refused_and_the_old_run_kept(tmp_path):
    out = tmp_path / "run"
    write_run(out, {"x.csv": "old"})
    (out / "rec.rrd").write_text("the user's own")
    before = listing(out)
    with pytest.raises(OutputError, match="rec.rrd was not written by an earlier"):
        write_run(out, {"x.csv": "new", "rec.rrd": "ours"})
    assert listing(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    write_run(out, {"x.csv": "new", "rec.rrd": "ours"}, force=True)  # --force: ours wins
    assert (out / "rec.rrd").read_text() == "ours"


def test_foreign_folders_are_refused_without_force_and_kept_with_it(tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "data.csv").write_text("precious")
    (out / "x.csv").write_text("same name as an output")
    with pytest.raises(OutputError, match=r"not empty and not an earlier output.*--force"):
        OutputDir(out, CMD)
    write_run(tmp_path / "other", {"a": "1"}, command="testbed other")
    with pytest.raises(OutputError, match="earlier output of `testbed other`"):
        OutputDir(tmp_path / "other", CMD)
    write_run(out, {"x.csv": "new"}, force=True)
    assert listing(out)["data.csv"] == "precious" and listing(out)["x.csv"] == "new"
    # now it is ours: no --force needed, and the user's file is still not ours
    write_run(out, {"y.csv": "1"})
    assert sorted(listing(out)) == [MARKER, "data.csv", "y.csv"]


@pytest.mark.parametrize("exchange", [True, False])
def test_replacing_works_with_and_without_rename_exchange(tmp_path, monkeypatch, exchange):
    renames: list[str] = []
    rename = os.rename
    monkeypatch.setattr(os, "rename", lambda a, b: (renames.append(os.fspath(b)), rename(a, b)))
    if not exchange:  # a C library or file system without renameat2
        monkeypatch.setattr(tempfiles, "_renameat2", lambda *a: False)
    out = tmp_path / "run"
    write_run(out, {"x": "1"})
    (out / "notes").write_text("n")
    renames.clear()
    write_run(out, {"x": "2"})
    assert listing(out)["x"] == "2" and listing(out)["notes"] == "n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]
    if not exchange:  # the two-rename path was taken: the previous run stepped aside
        assert any(".run.old-" in Path(b).name for b in renames), renames


def test_a_failed_run_leaves_the_previous_one_and_no_temporaries(tmp_path):
    out = tmp_path / "p" / "run"
    with pytest.raises(RuntimeError), OutputDir(out, CMD).staged() as d:
        (d / "x").write_text("half")
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []  # not even the parents it created
    write_run(out, {"x": "1"})
    with pytest.raises(KeyboardInterrupt), OutputDir(out, CMD).staged() as d:
        (d / "x").write_text("half")
        raise outdir.Terminated()
    assert listing(out)["x"] == "1" and sorted(p.name for p in out.parent.iterdir()) == ["run"]


def test_sweep_removes_dead_temporaries_only(tmp_path):
    dead = dead_pid()
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        (tmp_path / f".run.tmp-{dead}-abcdefgh").mkdir()
        (tmp_path / f".run.tmp-{dead}-abcdefgh" / "x").write_text("partial")
        (tmp_path / f".est.csv.tmp-{dead}-0123abcd.csv").write_text("partial")
        (tmp_path / f".run.tmp-{live.pid}-abcdefgh").mkdir()  # still being written
        (tmp_path / ".run.tmp-abcdefgh").mkdir()  # not our pattern (no PID): left alone
        (tmp_path / f"run.tmp-{dead}-abcdefgh").write_text("a user's file, no dot")
        # an interrupted two-rename swap: the previous run waits under .old, its name free
        (tmp_path / f".prev.old-{dead}-abcdefgh").mkdir()
        (tmp_path / f".prev.old-{dead}-abcdefgh" / "x").write_text("previous")
        (tmp_path / f".prev.tmp-{dead}-zzzzzzzz").mkdir()
        swept = outdir.sweep(tmp_path)
        assert len(swept) == 4
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([
            f".run.tmp-{live.pid}-abcdefgh", ".run.tmp-abcdefgh", f"run.tmp-{dead}-abcdefgh",
            "prev"])
        assert (tmp_path / "prev" / "x").read_text() == "previous"
    finally:
        live.kill()
        live.wait()


def test_files_and_folders_follow_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        write_run(tmp_path / "run", {"x": "1", "sub/y": "2"})
        outdir.atomic_write_text(tmp_path / "f.txt", "t")
    finally:
        os.umask(old)
    run = tmp_path / "run"
    assert run.stat().st_mode & 0o777 == 0o750
    assert (run / "sub").stat().st_mode & 0o777 == 0o750
    assert (run / MARKER).stat().st_mode & 0o777 == 0o640
    assert (tmp_path / "f.txt").stat().st_mode & 0o777 == 0o640


def test_paths_that_would_lose_data_are_refused(tmp_path, monkeypatch):
    (tmp_path / "exp").mkdir()
    scen = tmp_path / "exp" / "my.toml"
    scen.write_text("seed = 1\n")
    monkeypatch.chdir(tmp_path / "exp")
    for path, msg in (("", "empty path"), (".", "current folder"), ("..", "current folder"),
                      ("/", "root")):
        with pytest.raises(OutputError, match=msg):
            OutputDir(path, CMD, force=True)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(OutputError, match="holds the input"):
        OutputDir(tmp_path / "exp", CMD, force=True, inputs=[scen])
    with pytest.raises(OutputError, match="is the input"):
        OutputDir(scen, CMD, force=True, inputs=["exp/my.toml"])
    (tmp_path / "alias").symlink_to(tmp_path / "exp")
    with pytest.raises(OutputError, match="holds the input"):
        OutputDir(tmp_path / "alias", CMD, force=True, inputs=[scen])
    with pytest.raises(OutputError, match="a file is in the way"):
        OutputDir(scen, CMD, force=True)
    assert scen.read_text() == "seed = 1\n"


def test_safe_names_stay_one_component():
    for bad in ("../x", "/etc/passwd", "..", ".", "", "a/../../b", "x\x00y", "~root", "C:\\x"):
        s = outdir.safe_name(bad)
        assert s and "/" not in s and "\\" not in s and not s.startswith(".") and "\x00" not in s
    assert outdir.safe_name("single_v") == "single_v"
    assert outdir.safe_name("a/b", used=["a_b"]) == "a_b-2"


def test_single_file_outputs_are_recognised_or_refused(tmp_path):
    theirs = tmp_path / "notes.txt"
    theirs.write_text("mine")

    def is_ours(p: Path) -> bool:
        return p.read_text().startswith("OURS")

    with pytest.raises(OutputError, match="exists and is not our kind; use --force"):
        outdir.check_output_file(theirs, kind="our kind", recognise=is_ours)
    outdir.check_output_file(theirs, kind="our kind", recognise=is_ours, force=True)
    ours = tmp_path / "ours.txt"
    ours.write_text("OURS 1")
    outdir.check_output_file(ours, kind="our kind", recognise=is_ours)
    with pytest.raises(OutputError, match="is the input"):
        outdir.check_output_file(ours, kind="k", recognise=is_ours, force=True, inputs=[ours])
    with pytest.raises(OutputError, match="is a folder"):
        outdir.check_output_file(tmp_path, kind="k", recognise=is_ours, force=True)
    assert theirs.read_text() == "mine"
