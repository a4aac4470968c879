"""Bad inputs through the simulator's commands, as a user would meet them (subprocesses).

    python benchmarks/input_sweep_sim.py [--only PREFIX] [--timeout S] [--list] [-v]

Every case runs in a scratch folder of its own (`testbed run/simulate/slam/campaign`, or a
short script driving `RelockEnv`), under a 6 GiB address-space limit and a timeout, and is
sorted into one outcome:

- ``ok``: garbage refused with one line on stderr and exit 2 (env: one `EnvError` line), or a
  valid input accepted (exit 0);
- ``traceback``: a Python traceback on stderr (or any exit status other than 0 and 2);
- ``hang``: still running at the timeout;
- ``garbage accepted``: exit 0 on an input that must be refused;
- ``valid refused``: exit 2 on an input that must work (e.g. a short run);
- ``not one line``: exit 2 with an empty or multi-line message;
- ``outside out``: a file created or changed outside the command's output directory;
- ``input changed``: an input file modified or removed.

Cases marked ``either`` may exit 0 or give one line with exit 2. Prints one row per case and
the counts per outcome; exits 1 when any case is not ``ok``. `suites(input_sweep)` gives the
same cases as suites of `benchmarks/input_sweep.py`, to run them with that runner.

(About 600 lines: a catalogue of cases, a few lines each, beside one runner.)
"""

from __future__ import annotations

import argparse
import hashlib
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
#: Address-space limit of every case [bytes]: a huge allocation fails fast, it never takes
#: the machine's memory from the other processes.
AS_LIMIT_BYTES = 6 * 2**30
#: A run as short as this keeps the sweep quick (it is legal: short runs must work).
SHORT = ["--set", "duration_s=3"]


@dataclass
class Case:
    """One input: `argv` after `testbed` (or `env` code), the files it reads, what it expects.

    expect: "error" (garbage: one line, exit 2), "ok" (valid: exit 0) or "either".
    out: the folder the command may write (relative to the case's folder); None: none.
    rewrites: names of files in `out` the command may replace (its outputs); every other file
    that was there before must be left as it was.
    setup: builds inputs in the case's folder (after `files` are written).
    """

    command: str
    name: str
    argv: list[str]
    expect: str = "error"
    files: dict[str, bytes | str] = field(default_factory=dict)
    out: str | None = "out"
    rewrites: tuple[str, ...] = ()
    setup: Callable[[Path], None] | None = None
    env_code: str | None = None


# ---------------------------------------------------------------- helpers for the cases


def _toml(body: str) -> str:
    return body.strip() + "\n"


def _banner_scene(n_pops: int, rows: int = 200, cols: int = 200, duration_s: float = 3.0) -> str:
    """A scene with one banner and `n_pops` tag grids of rows × cols on it."""
    pops = "".join(f'[[tags]]\nkind = "banner"\nbanner = "b"\nrows = {rows}\ncols = {cols}\n'
                   f'prefix = "p{k}_"\n\n' for k in range(n_pops))
    return (f'duration_s = {duration_s}\n\n[[space.banners]]\nname = "b"\ncenter_m = [3.0, 3.5]\n'
            f'yaw_deg = -90.0\nwidth_m = 2.0\nheight_m = 2.0\n\n{pops}'
            '[route]\nkind = "straight"\nstart_m = [1.5, 2.5]\nlength_m = 4.0\n')


def _simulated(argv: list[str]) -> Callable[[Path], None]:
    """A setup that simulates a short run into ./run (the input of `testbed slam`)."""

    def setup(d: Path) -> None:
        subprocess.run([sys.executable, "-m", "sim.cli", "simulate", *argv, "--out",
                        str(d / "run"), "--no-progress"], check=True, cwd=d,
                       capture_output=True, env=_env())

    return setup


_RUN_CACHE: dict[tuple[str, ...], Path] = {}


def _run_dir(argv: list[str], edit: Callable[[Path], None] | None = None) -> Callable[[Path], None]:
    """A setup: a copy of a short simulated run in ./run (simulated once per argv), edited."""

    def setup(d: Path) -> None:
        key = tuple(argv)
        if key not in _RUN_CACHE:
            src = Path(tempfile.mkdtemp(prefix="sweep-run-"))
            _simulated(argv)(src)
            _RUN_CACHE[key] = src / "run"
        shutil.copytree(_RUN_CACHE[key], d / "run")
        if edit is not None:
            edit(d / "run")

    return setup


def _remove(name: str) -> Callable[[Path], None]:
    return lambda r: (r / name).unlink()


def _replace(name: str, data: bytes) -> Callable[[Path], None]:
    return lambda r: (r / name).write_bytes(data)


def _truncate(name: str, frac: float) -> Callable[[Path], None]:
    def edit(r: Path) -> None:
        b = (r / name).read_bytes()
        (r / name).write_bytes(b[: int(len(b) * frac)])

    return edit


def _scans(kind: str) -> Callable[[Path], None]:
    """Rewrite run/scans.npz: "none" (0 scans), "one" (1 scan), "empty" (no points)."""

    def edit(r: Path) -> None:
        import numpy as np

        from slam.io import ScanLog, read_scans, write_scans

        log = read_scans(r / "scans.npz")
        if kind == "none":
            new = ScanLog.from_scans(np.zeros(0), [], log.T_base_lidar, log.planar,
                                     log.max_range_m)
        elif kind == "one":
            new = ScanLog.from_scans(log.t_s[:1], [log.scan(0)], log.T_base_lidar, log.planar,
                                     log.max_range_m)
        else:
            new = ScanLog.from_scans(log.t_s, [np.zeros((0, 3))] * len(log), log.T_base_lidar,
                                     log.planar, log.max_range_m)
        write_scans(r / "scans.npz", new)

    return edit


def _claim_points(n: int) -> Callable[[Path], None]:
    """Rewrite scans.npz's points header to declare n points (same file length)."""

    def edit(r: Path) -> None:
        import re
        import zipfile

        src = r / "scans.npz"
        tmp = r / "scans.tmp"
        with zipfile.ZipFile(src) as zin, zipfile.ZipFile(tmp, "w") as zout:
            for name in zin.namelist():
                data = zin.read(name)
                if name == "points_xyz.npy":
                    end = data.index(b"\n")
                    hdr = data[:end].decode("latin1")
                    new = re.sub(r"'shape': \(\d+, 3\)", f"'shape': ({n}, 3)", hdr)
                    data = new.ljust(len(hdr)).encode("latin1") + data[end:]
                zout.writestr(name, data)
        tmp.replace(src)

    return edit


def _tum_edit(name: str, fn: Callable[[list[str]], list[str]]) -> Callable[[Path], None]:
    def edit(r: Path) -> None:
        lines = (r / name).read_text().splitlines()
        (r / name).write_text("\n".join(fn(lines)) + "\n")

    return edit


def _nan_line(lines: list[str]) -> list[str]:
    k = len(lines) // 2
    parts = lines[k].split()
    parts[1] = "nan"
    return lines[:k] + [" ".join(parts)] + lines[k + 1:]


def _backwards(lines: list[str]) -> list[str]:
    return lines[::-1]


_ENV_PRELUDE = """
import numpy as np
import sim
from sim.envs import ENV_SPECS, LAB_ID
from sim.envs.relock_env import EnvError, RelockEnv
LAB = dict(ENV_SPECS[LAB_ID], time_budget_s=4.0)
try:
{body}
except EnvError as exc:
    import sys
    print(exc, file=sys.stderr)
    raise SystemExit(2)
"""


def _env_case(name: str, body: str, expect: str = "error",
              files: dict[str, bytes | str] | None = None) -> Case:
    code = _ENV_PRELUDE.format(body="\n".join("    " + ln for ln in body.strip().splitlines()))
    return Case("env", name, [], expect=expect, out=None, env_code=code, files=files or {})


# ---------------------------------------------------------------- the catalogue

NON_UTF8 = b'name = "x"\nduration_s = 3\n# caf\xe9 \xff\xfe\n'


def cases() -> list[Case]:
    c: list[Case] = []
    add = c.append
    # ---------------- scenario files (testbed simulate; run shares the loader)
    for cmd in ("simulate", "run"):
        extra = ["--no-recording"] if cmd == "run" else []
        add(Case(cmd, "non-UTF-8 scenario file", ["bad.toml", "--out", "out", *extra],
                 files={"bad.toml": NON_UTF8}))
        add(Case(cmd, "scenario is not TOML", ["bad.toml", "--out", "out", *extra],
                 files={"bad.toml": "duration_s = = 3\n["}))
        add(Case(cmd, "scenario file missing", ["nope.toml", "--out", "out", *extra]))
        add(Case(cmd, "scenario path is a directory", ["adir/", "--out", "out", *extra],
                 setup=lambda d: (d / "adir").mkdir()))
        add(Case(cmd, "unknown built-in name", ["no_such_scenario", "--out", "out", *extra]))
        add(Case(cmd, "short run 3 s", [*SHORT, "--out", "out", *extra], expect="ok"))
    sim = "simulate"
    for label, body in [
        ("unknown key", "duration_s = 3\ncolour = 'red'"),
        ("wrong type", "duration_s = 'long'"),
        ("duration_s = 1e9", "duration_s = 1e9"),
        ("duration_s = inf", "duration_s = inf"),
        ("duration_s = nan", "duration_s = nan"),
        ("duration_s = -5", "duration_s = -5"),
        ("seed = -1", "seed = -1\nduration_s = 3"),
        ("room size nan", "duration_s = 3\n[space.room]\nsize_m = [nan, 6.0, 3.0]"),
        ("room size negative", "duration_s = 3\n[space.room]\nsize_m = [-8.0, 6.0, 3.0]"),
        ("room 1e9 m", "duration_s = 3\n[space.room]\nsize_m = [1e9, 1e9, 3.0]"),
        ("room height inf", "duration_s = 3\n[space.room]\nsize_m = [8.0, 6.0, inf]"),
        ("box size negative", "duration_s = 3\n[[space.clutter]]\nname = 'b'\n"
                              "center_m = [6.0, 5.0, 0.5]\nsize_m = [-1.0, 0.5, 0.5]"),
        ("box centre nan", "duration_s = 3\n[[space.clutter]]\nname = 'b'\n"
                           "center_m = [nan, 5.0, 0.5]\nsize_m = [0.5, 0.5, 0.5]"),
        ("banner yaw inf", "duration_s = 3\n[[space.banners]]\nname = 'b'\n"
                           "center_m = [4.0, 5.0]\nyaw_deg = inf"),
        ("tag at nan", "duration_s = 3\n[[tags]]\nkind = 'explicit'\n"
                       "tags = [{id = 't', pos_m = [nan, 1.0, 1.0]}]"),
        ("tag dipole zero", "duration_s = 3\n[[tags]]\nkind = 'explicit'\n"
                            "tags = [{id = 't', pos_m = [4.0, 4.0, 1.0], dipole = [0, 0, 0]}]"),
        ("tag prefix of 10^6 characters", "duration_s = 3\n[[space.banners]]\nname = 'b'\n"
                                          "center_m = [4.0, 5.0]\n[[tags]]\nkind = 'banner'\n"
                                          f"banner = 'b'\nprefix = '{'x' * 10**6}'"),
        ("reads_lost_fraction = 1", "duration_s = 3\n[faults]\nreads_lost_fraction = 1.0"),
        ("reads_lost_fraction = -0.1", "duration_s = 3\n[faults]\nreads_lost_fraction = -0.1"),
        ("wheel slip factor nan", "duration_s = 3\n[[faults.wheel_slip]]\nt_start_s = 0\n"
                                  "t_end_s = 1\nfactor = nan"),
        ("robot speed inf", "[robot]\nspeed_mps = inf"),
        ("robot speed 0", "[robot]\nspeed_mps = 0"),
        ("start pose nan", "duration_s = 3\n[robot]\nstart_xy_m = [nan, 1.0]"),
        ("start yaw inf", "duration_s = 3\n[robot]\nstart_yaw_deg = inf"),
        ("antenna height nan", "duration_s = 3\n[[robot.antennas]]\nid = '1'\nheight_m = nan"),
        ("antenna x inf", "duration_s = 3\n[[robot.antennas]]\nid = '1'\nheight_m = 1.0\n"
                          "x_m = inf"),
        ("lidar min range > max", "duration_s = 3\n[robot.lidar]\nmin_range_m = 40.0\n"
                                  "max_range_m = 30.0"),
        ("lidar 4096 x 128 rays for 2 h", "duration_s = 7200\n[robot.lidar]\nbeams = 4096\n"
                                          "channels = 128"),
        ("route length 1e9 m", "[route]\nkind = 'straight'\nlength_m = 1e9"),
        ("route spacing 1e-9 m", "duration_s = 3\n[route]\nspacing_m = 1e-9"),
        ("route width nan", "duration_s = 3\n[route]\nwidth_m = nan"),
        ("route heading inf", "duration_s = 3\n[route]\nheading_deg = inf"),
        ("aisle patrol 1e9 m apart", "duration_s = 3\n[route]\nkind = 'aisle_patrol'\n"
                                     "end_x_m = 5.0\naisle_y_m = [1.0, 1e9]"),
        ("waypoint nan", "duration_s = 3\n[route]\nkind = 'waypoints'\n"
                         "waypoints_m = [[1.0, 1.0], [nan, 2.0]]"),
        ("wall of zero length", "duration_s = 3\n[[space.walls]]\nname = 'w'\n"
                                "start_m = [5.0, 5.0]\nend_m = [5.0, 5.0]"),
        ("reader tx power nan", "duration_s = 3\n[reader]\ntx_power_dbm = nan"),
        ("reader shadow inf", "duration_s = 3\n[reader.channel]\nshadow_db = inf"),
        ("antenna sequence names no antenna", "duration_s = 3\n[reader]\n"
                                              "antenna_sequence = ['9']"),
        ("reader dead antenna unknown", "duration_s = 3\n[[reader.faults.dead_antennas]]\n"
                                        "antenna = '9'\nstart_s = 0\nend_s = 1"),
        ("racks: 10^5 racks", "duration_s = 3\n" + "".join(
            f"[[space.racks]]\nname = 'r{k}'\ncenter_m = [4.0, 5.0]\n" for k in range(100_000))),
    ]:
        add(Case(sim, label, ["s.toml", "--out", "out"], files={"s.toml": _toml(body)}))
    add(Case(sim, "10^6 tags", ["s.toml", "--out", "out"], files={"s.toml": _banner_scene(25)}))
    add(Case(sim, "10^5 tags in view for 1 s (legal)", ["s.toml", "--out", "out"], expect="ok",
             files={"s.toml": _banner_scene(5, 200, 100, 1.0)}))
    add(Case(sim, "a waypoint repeated (legal)", ["s.toml", "--out", "out"], expect="ok",
             files={"s.toml": _toml("duration_s = 3\n[route]\nkind = 'waypoints'\n"
                                    "waypoints_m = [[1.5, 1.5], [1.5, 1.5], [2.5, 2.0]]")}))
    add(Case(sim, "lidar blackout over the whole run",
             [*SHORT, "--set", "faults.lidar_blackout=[[0.0, 1000.0]]", "--out", "out"],
             expect="ok"))
    # ---------------- --set overrides
    for label, sets in [
        ("--set unknown key robot.speed", ["robot.speed=0.1"]),
        ("--set unknown top-level key", ["speed=0.1"]),
        ("--set bad TOML", ["duration_s=[1,"]),
        ("--set bad TOML on a string field", ["name=[1,"]),
        ("--set no '='", ["duration_s"]),
        ("--set empty key", ["=5"]),
        ("--set a..b", ["robot..speed_mps=0.1"]),
        ("--set a section to a number", ["robot=5"]),
        ("--set into a list", ["tags.0.rows=5"]),
        ("--set nan", ["robot.speed_mps=nan"]),
        ("--set inf duration", ["duration_s=inf"]),
        ("--set 1e9 duration", ["duration_s=1e9"]),
        ("--set huge seed", ["seed=99999999999999999999999", "duration_s=3"]),
        ("--set non-UTF-8 value", ["name=caf\udce9"]),
    ]:
        argv = [a for s in sets for a in ("--set", s)]
        add(Case(sim, label, [*argv, "--out", "out"]))
    add(Case(sim, "--set a valid string", ["--set", "description=ok", *SHORT, "--out", "out"],
             expect="ok"))
    # ---------------- testbed run: degenerate sensor data
    run = "run"
    for label, sets, expect in [
        ("short run 5 s", ["duration_s=5"], "ok"),
        ("short run 10 s", ["duration_s=10"], "ok"),
        ("short run 12 s", ["duration_s=12"], "ok"),
        ("short run 1 s", ["duration_s=1"], "ok"),
        ("lidar blackout over the whole run", ["duration_s=5",
                                               "faults.lidar_blackout=[[0.0, 1000.0]]"], "ok"),
        ("lidar blackout but the first 0.15 s", ["duration_s=6",
                                                 "faults.lidar_blackout=[[0.15, 1000.0]]"], "ok"),
        ("lidar dropout 0.999", ["duration_s=4", "robot.lidar.dropout=0.999"], "ok"),
        ("every read lost but one in 10^4", ["duration_s=4",
                                             "faults.reads_lost_fraction=0.9999"], "ok"),
        ("every antenna dead", ["duration_s=4", "faults.antenna_dead=[{antenna='1', t_start_s=0, "
                                "t_end_s=100}, {antenna='2', t_start_s=0, t_end_s=100}, "
                                "{antenna='3', t_start_s=0, t_end_s=100}, {antenna='4', "
                                "t_start_s=0, t_end_s=100}]"], "ok"),
    ]:
        argv = [a for s in sets for a in ("--set", s)]
        add(Case(run, label, [*argv, "--out", "out", "--no-recording"], expect=expect))
    add(Case(run, "--ci-threshold nan", [*SHORT, "--ci-threshold", "nan", "--out", "out"]))
    add(Case(run, "--ci-threshold -1", [*SHORT, "--ci-threshold", "-1", "--out", "out"]))
    # ---------------- testbed slam: the run directory it reads
    slam = "slam"
    sim_argv = ["--set", "duration_s=14"]
    made = ("trajectory_est.tum", "map.pgm", "map.yaml", "map.ply", "slam_config.json")
    add(Case(slam, "valid 14 s run", ["run"], expect="ok", out="run", rewrites=made,
             setup=_run_dir(sim_argv)))
    add(Case(slam, "valid 6 s run", ["run"], expect="ok", out="run", rewrites=made,
             setup=_run_dir(["--set", "duration_s=6"])))
    add(Case(slam, "run dir missing", ["run"], out="run"))
    add(Case(slam, "run dir is a file", ["run"], out="run", files={"run": "x"}))
    for label, edit, expect in [
        ("scans.npz missing", _remove("scans.npz"), "error"),
        ("odometry.tum missing", _remove("odometry.tum"), "error"),
        ("scans.npz random bytes", _replace("scans.npz", os.urandom(4096)), "error"),
        ("scans.npz truncated", _truncate("scans.npz", 0.5), "error"),
        ("scans.npz empty file", _replace("scans.npz", b""), "error"),
        ("scans.npz header claims 10^11 points", _claim_points(10**11), "error"),
        ("scans.npz is a .npy", _replace("scans.npz", b"\x93NUMPY\x01\x00v\x00{'descr': "
                                         b"'<f8', 'fortran_order': False, 'shape': (0,), }"
                                         + b" " * 53 + b"\n"), "error"),
        ("scans.npz with 0 scans", _scans("none"), "error"),
        ("scans.npz with 1 scan", _scans("one"), "error"),
        ("scans.npz all scans without points", _scans("empty"), "error"),
        ("odometry.tum truncated mid-line", _truncate("odometry.tum", 0.5), "error"),
        ("odometry.tum non-UTF-8", _replace("odometry.tum", NON_UTF8), "error"),
        ("odometry.tum empty", _replace("odometry.tum", b""), "error"),
        ("odometry.tum with nan", _tum_edit("odometry.tum", _nan_line), "error"),
        ("odometry.tum time backwards", _tum_edit("odometry.tum", _backwards), "error"),
        ("scenario.toml corrupt", _replace("scenario.toml", b"seed = = 1"), "error"),
        ("scenario.toml non-UTF-8", _replace("scenario.toml", NON_UTF8), "error"),
        ("trajectory_gt.tum corrupt", _replace("trajectory_gt.tum", b"0 1 2\n"), "error"),
        ("trajectory_gt.tum non-UTF-8", _replace("trajectory_gt.tum", NON_UTF8), "error"),
    ]:
        add(Case(slam, label, ["run"], expect=expect, out="run", rewrites=made,
                 setup=_run_dir(sim_argv, edit)))
    # ---------------- testbed campaign
    camp = "campaign"
    add(Case(camp, "--only unknown", ["--only", "nope", "--out", "out"]))
    add(Case(camp, "--set unknown key", ["--only", "single_v", "--set", "robot.speed=1",
                                         "--out", "out"]))
    add(Case(camp, "--set duration 1e9", ["--only", "single_v", "--set", "duration_s=1e9",
                                          "--out", "out"]))
    add(Case(camp, "--only a non-UTF-8 file", ["--only", "bad.toml", "--out", "out"],
             files={"bad.toml": NON_UTF8}))
    add(Case(camp, "short replica", ["--only", "single_v", *SHORT, "--out", "out",
                                     "--no-recording"], expect="ok"))
    # ---------------- the gymnasium env
    for label, body in [
        ("NaN action", "env = RelockEnv(**LAB); env.reset(seed=0)\n"
                       "env.step(np.array([np.nan, 0.0], np.float32))\n"
                       "assert np.isfinite(env.pose_estimate()).all(), 'pose is NaN'"),
        ("inf action", "env = RelockEnv(**LAB); env.reset(seed=0)\n"
                       "env.step(np.array([np.inf, 0.0]))"),
        ("action of 3 numbers", "env = RelockEnv(**LAB); env.reset(seed=0)\n"
                                "env.step(np.zeros(3))"),
        ("action a string", "env = RelockEnv(**LAB); env.reset(seed=0)\nenv.step('go')"),
        ("action None", "env = RelockEnv(**LAB); env.reset(seed=0)\nenv.step(None)"),
        ("step after the episode ended",
         "env = RelockEnv(**LAB); env.reset(seed=0)\n"
         "for _ in range(4): env.step(np.array([1.0, 0.0], np.float32))\n"
         "env.step(np.array([1.0, 0.0], np.float32))"),
        ("step after a collision",
         "env = RelockEnv(**dict(LAB, start_pose=(2.0, 2.0, 90.0), time_budget_s=200.0))\n"
         "env.reset(seed=0)\nterm = False\n"
         "for _ in range(200):\n"
         "    _, _, term, trunc, _ = env.step(np.array([1.0, 0.0], np.float32))\n"
         "    if term or trunc: break\n"
         "assert term\nenv.step(np.array([1.0, 0.0], np.float32))"),
        ("step before reset", "env = RelockEnv(**LAB); env.step(np.zeros(2))"),
        ("start pose NaN", "RelockEnv(**dict(LAB, start_pose=(float('nan'), 2.0, 0.0)))"),
        ("start pose inf yaw", "RelockEnv(**dict(LAB, start_pose=(2.0, 2.0, float('inf'))))"),
        ("start pose outside the room", "RelockEnv(**dict(LAB, start_pose=(50.0, 2.0, 0.0)))"),
        ("start pose negative", "RelockEnv(**dict(LAB, start_pose=(-1.0, 2.0, 0.0)))"),
        ("unknown option", "RelockEnv(**dict(LAB, colour='red'))"),
        ("time budget nan", "RelockEnv(**dict(LAB, time_budget_s=float('nan')))"),
        ("time budget -1", "RelockEnv(**dict(LAB, time_budget_s=-1.0))"),
        ("ci threshold inf", "RelockEnv(**dict(LAB, ci_threshold_m=float('inf')))"),
        ("reward weight nan", "RelockEnv(**dict(LAB, reward={'collision': float('nan')}))"),
        ("crop nan", "RelockEnv(**dict(LAB, crop_x_m=(float('nan'), 5.0)))"),
        ("unknown scenario", "RelockEnv(**dict(LAB, scenario='nope'))"),
        ("antennas empty", "RelockEnv(**dict(LAB, antennas=()))"),
        ("reset with an unknown option", "env = RelockEnv(**LAB)\n"
                                         "env.reset(seed=0, options={'colour': 'red'})"),
        ("reset with options not a dict", "env = RelockEnv(**LAB)\n"
                                          "env.reset(seed=0, options=5)"),
        ("reset with seed -1", "env = RelockEnv(**LAB)\nenv.reset(seed=-1)"),
    ]:
        add(_env_case(label, body))
    add(_env_case("scenario non-UTF-8 file", "RelockEnv(**dict(LAB, scenario='bad.toml'))",
                  files={"bad.toml": NON_UTF8}))
    add(_env_case("a valid episode", "env = RelockEnv(**LAB); env.reset(seed=0)\n"
                  "for _ in range(4): env.step(np.array([1.0, 0.0], np.float32))\n"
                  "env.reset(seed=1, options={})\n"
                  "env.step(np.array([1.0, 0.0], np.float32))", expect="ok"))
    return c


# ---------------------------------------------------------------- as input_sweep.py suites


def suites(sweep: Any) -> list[Any]:
    """This catalogue as suites of `benchmarks/input_sweep.py` (pass that module): one
    `sweep.Suite` per command, each case a `sweep.Case` whose `build` writes the files, runs
    the setup and returns the arguments ("error" cases reject, "ok" cases accept). E.g.
    ``SUITES += input_sweep_sim.suites(sys.modules[__name__])`` in input_sweep.py."""
    import atexit

    atexit.register(_drop_run_cache)
    out: dict[str, Any] = {}
    for c in cases():
        if c.env_code is not None:
            key, prefix = "env (RelockEnv)", [sys.executable, "-c"]
        else:
            key, prefix = f"testbed {c.command}", [sys.executable, "-m", "sim.cli", c.command]
        suite = out.setdefault(key, sweep.Suite(key, prefix))

        def build(folder: Path, c: Case = c) -> list[str]:
            _materialise(c, folder)
            if c.env_code is not None:
                return [c.env_code]
            extra = ["--no-progress"] if c.command in ("run", "simulate", "campaign") else []
            return [*c.argv, *extra]

        # testbed slam writes into the run directory it reads: every input file there is
        # watched, and a line naming the directory (or a file in it) names the input
        slam = c.command == "slam"
        # (the files a valid `testbed slam` run writes into the directory are its outputs)
        outputs = ((c.out,) if c.out is not None and not slam
                   else tuple(f"{c.out}/{f}" for f in (*c.rewrites, ".relock-out.json")))
        suite.cases.append(sweep.Case(c.name, c.command, build,
                                      expect="accept" if c.expect == "ok" else "reject",
                                      names=("run",) if slam else (), outputs=outputs))
    return list(out.values())


def _drop_run_cache() -> None:
    for run_dir in _RUN_CACHE.values():  # the simulated runs the slam cases copied
        shutil.rmtree(run_dir.parent, ignore_errors=True)
    _RUN_CACHE.clear()


# ---------------------------------------------------------------- running one case


def _materialise(case: Case, d: Path) -> None:
    """Write a case's files into folder d and run its setup."""
    for name, data in case.files.items():
        p = d / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, bytes):
            p.write_bytes(data)
        else:
            p.write_text(data)
    if case.setup is not None:
        case.setup(d)


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (AS_LIMIT_BYTES, AS_LIMIT_BYTES))
    os.nice(5)


def _snapshot(d: Path) -> dict[str, str]:
    out = {}
    for p in sorted(d.rglob("*")):
        if p.is_file() and not p.is_symlink():
            out[str(p.relative_to(d))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@dataclass
class Outcome:
    case: Case
    verdict: str
    rc: int | None
    message: str
    wall_s: float


def run_case(case: Case, timeout_s: float) -> Outcome:
    d = Path(tempfile.mkdtemp(prefix="sweep-"))
    try:
        _materialise(case, d)
        before = _snapshot(d)
        if case.env_code is not None:
            cmd = [sys.executable, "-c", case.env_code]
        else:
            cmd = [sys.executable, "-m", "sim.cli", case.command, *case.argv]
            if case.command in ("run", "simulate", "campaign"):
                cmd.append("--no-progress")
        t0 = time.perf_counter()
        try:
            p = subprocess.run(cmd, cwd=d, capture_output=True, timeout=timeout_s, env=_env(),
                               preexec_fn=_limit)
        except subprocess.TimeoutExpired:
            return Outcome(case, "hang", None, f"still running after {timeout_s:.0f} s",
                           time.perf_counter() - t0)
        wall = time.perf_counter() - t0
        err = p.stderr.decode("utf-8", "replace")
        lines = [ln for ln in err.splitlines() if ln.strip()]
        after = _snapshot(d)
        verdict = _verdict(case, p.returncode, err, lines, before, after)
        msg = lines[-1] if lines else ""
        return Outcome(case, verdict, p.returncode, msg[:160], wall)
    finally:
        shutil.rmtree(d, ignore_errors=True)


def _verdict(case: Case, rc: int, err: str, lines: list[str], before: dict[str, str],
             after: dict[str, str]) -> str:
    if "Traceback (most recent call last)" in err or rc not in (0, 2):
        return "traceback"
    out = case.out
    inputs_changed = [k for k, h in before.items() if after.get(k) != h
                      and not (out is not None and k.startswith(out + "/")
                               and Path(k).name in case.rewrites)]
    if inputs_changed:
        return "input changed"
    outside = [k for k in after if k not in before
               and (out is None or not (k == out or k.startswith(out + "/")))]
    if outside:
        return "outside out"
    if rc == 0:
        return "garbage accepted" if case.expect == "error" else "ok"
    if len(lines) != 1:
        return "not one line"
    return "valid refused" if case.expect == "ok" else "ok"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", metavar="PREFIX", help="cases whose command starts with PREFIX")
    ap.add_argument("--timeout", type=float, default=90.0, metavar="S")
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    ap.add_argument("-v", "--verbose", action="store_true", help="print every message")
    a = ap.parse_args(argv)
    todo = [c for c in cases() if a.only is None or c.command.startswith(a.only)]
    if a.list:
        for c in todo:
            print(f"{c.command:<9} {c.expect:<6} {c.name}")
        return 0
    counts: Counter[str] = Counter()
    per_cmd: dict[str, Counter[str]] = {}
    try:
        for c in todo:
            o = run_case(c, a.timeout)
            counts[o.verdict] += 1
            per_cmd.setdefault(c.command, Counter())[o.verdict] += 1
            if o.verdict != "ok" or a.verbose:
                print(f"{o.verdict:<16} {c.command:<9} {c.name}: rc={o.rc} {o.message}",
                      flush=True)
    finally:
        _drop_run_cache()
    print(f"\n{len(todo)} cases:", ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    for cmd, cnt in per_cmd.items():
        print(f"  {cmd:<9}", ", ".join(f"{k} {v}" for k, v in sorted(cnt.items())))
    return 0 if set(counts) <= {"ok"} else 1


if __name__ == "__main__":
    raise SystemExit(main())
