"""``brachiation batch`` on a real local Dask cluster (loopback, 2 worker processes), issue 15.

Every bake is a real ``python -m brachiation bake`` subprocess (bpy), launched by the batch
command, itself a subprocess: ``brachiation`` must be importable (the venv's link from ``make
setup``, or PYTHONPATH, which the subprocesses inherit).  This file imports no bpy itself.

The clips are short (1 s of the demo's mid-level traverse, 25 frames) and the high-level job
searches one forward swing (a few seconds per seed), so that the file stays a few minutes even
on a shared machine: about 30 bake processes in all.
"""
import copy
import csv
import json
import os
import pathlib
import signal
import socket
import subprocess
import struct
import sys
import threading
import time
import zlib

import pytest

from brachiation_addon import batch

ROOT = pathlib.Path(__file__).resolve().parents[2]
DEMO = json.loads((ROOT / "demo" / "demo_spec.json").read_text())
ANGLES = (-50.0, -49.0, -48.0, -47.0, -46.0, -45.0)  # the six jobs' start angles (theta_h)
COMPARED = ("summary", "events", "frames", "model", "midlevel", "torque_keys", "fps",
            "frame_start", "frame_end", "controller")


def _spec(angle: float, frame_end: int = 25) -> dict:
    spec = copy.deepcopy(DEMO)
    spec["start"]["holding_arm_angle_deg"] = angle
    spec["frame_end"] = frame_end
    return spec


def _run(*argv, timeout=300):
    """``python -m brachiation ARGV`` -> CompletedProcess (text)."""
    return subprocess.run([sys.executable, "-m", "brachiation", *map(str, argv)],
                          capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL, env=_env())


def _env() -> dict:
    """This process's environment (PYTHONPATH included, if set) without the bpy tests'
    BLENDER_USER_RESOURCES (``pytest tests`` loads them first): each command isolates itself."""
    env = dict(os.environ)
    env.pop("BLENDER_USER_RESOURCES", None)
    return env


def _batch(jobs: pathlib.Path, out: pathlib.Path, timeout=300):
    return _run("batch", "--jobs", jobs, "--out", out, "--workers", 2, timeout=timeout)


def _results(out: pathlib.Path) -> dict:
    return {r["name"]: r for r in json.loads((out / "results.json").read_text())["jobs"]}


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, dead but not reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as handle:
            return handle.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
    except OSError:  # no /proc
        try:
            os.kill(pid, 0)
            return True
        except ProcessLookupError:
            return False


def _signal_masks(pid: int):
    """(signals ignored, signals caught) by process ``pid`` (Linux /proc), or None."""
    try:
        with open(f"/proc/{pid}/status") as handle:
            fields = dict(line.split(":", 1) for line in handle if ":" in line)
    except OSError:
        return None

    def signals(mask: str):
        bits = int(mask.strip(), 16)
        return {n for n in range(1, 65) if bits >> (n - 1) & 1}
    return signals(fields["SigIgn"]), signals(fields["SigCgt"])


def _figures(report: dict) -> dict:
    return {k: report[k] for k in COMPARED if k in report}


def _assert_clean(out: pathlib.Path, names, render=()):
    """DIR holds exactly the finished jobs' outputs and the results: nothing partial, no
    temporary folder, no lock."""
    expected = {"results.json", "results.csv"}
    for n in names:
        expected |= {f"{n}.blend", f"{n}_REPORT.json"} | ({f"{n}.png"} if n in render else set())
    assert set(os.listdir(out)) == expected


@pytest.fixture(scope="module")
def six(tmp_path_factory):
    """Six mid-level jobs (one rendered) and a bad spec, batched; and the same six baked one
    by one with ``brachiation bake`` (the reference)."""
    base = tmp_path_factory.mktemp("batch")
    jobs = []
    for i, angle in enumerate(ANGLES):
        (base / f"shot{i}.json").write_text(json.dumps(_spec(angle)))
        jobs.append({"name": f"shot{i}", "spec": f"shot{i}.json", "controller": "mid",
                     **({"render": True} if i == 0 else {})})
    bad = _spec(-50.0)
    bad["holders"][1] = [0.9, "a"]
    (base / "bad.json").write_text(json.dumps(bad))
    jobs.append({"name": "bad", "spec": "bad.json", "controller": "mid"})
    (base / "jobs.json").write_text(json.dumps({"jobs": jobs}))
    out = base / "out"

    ref = base / "ref"
    refs = {}

    def bake_ref(i):
        proc = _run("bake", "--spec", base / f"shot{i}.json", "--controller", "mid",
                    "--out", ref / f"shot{i}.blend", "--report", ref / f"shot{i}_REPORT.json")
        assert proc.returncode == 0, proc.stderr
        refs[f"shot{i}"] = json.loads((ref / f"shot{i}_REPORT.json").read_text())

    for pair in ((0, 1), (2, 3), (4, 5)):  # one by one, two at a time (2 cores)
        threads = [threading.Thread(target=bake_ref, args=(i,)) for i in pair]
        [t.start() for t in threads]
        [t.join() for t in threads]
    assert len(refs) == 6

    t0 = time.perf_counter()
    proc = _batch(base / "jobs.json", out)
    wall = time.perf_counter() - t0
    return {"base": base, "out": out, "proc": proc, "refs": refs, "wall": wall}


def test_six_jobs_give_the_one_by_one_reports_and_a_bad_spec_fails_alone(six):
    out, proc, refs = six["out"], six["proc"], six["refs"]
    assert proc.returncode == batch.EXIT_JOBS_FAILED, proc.stderr  # one job failed
    rows = _results(out)
    assert list(rows) == [f"shot{i}" for i in range(6)] + ["bad"]
    for name, ref in refs.items():
        row = rows[name]
        assert row["status"] == "ok" and row["attempts"] == 1 and row["error"] is None, row
        got = json.loads((out / f"{name}_REPORT.json").read_text())
        assert _figures(got) == _figures(ref), name
        assert got["inputs"]["out"] == str(out / f"{name}.blend")
        fig = batch.report_figures(ref)
        for key in ("holders_reached", "grasps", "time_per_holder_s", "energy_lost_j"):
            assert row[key] == fig[key], (name, key)
        assert row["wall_time_s"] > 0
    # the figures differ between the jobs (six different bakes, not one six times)
    assert len({json.dumps(r["summary"], sort_keys=True) for r in refs.values()}) == 6
    assert any(rows[n]["holders_reached"] for n in refs)
    # the bad spec: failed with the single bake's one error line (README, "Command line"),
    # the others completed
    bad_line = 'brachiation: error: spec.holders[1][1]: expected a number, got "a"'
    assert rows["bad"]["status"] == "failed" and rows["bad"]["error"] == bad_line
    assert f"bad failed: {bad_line}" in proc.stdout
    _assert_clean(out, [f"shot{i}" for i in range(6)], render={"shot0"})
    png = (out / "shot0.png").read_bytes()
    assert png.startswith(b"\x89PNG") and len(png) > 1000
    # results.csv: one row per job, the same status and error
    with open(out / "results.csv", newline="") as handle:
        csv_rows = {r["name"]: r for r in csv.DictReader(handle)}
    assert list(csv_rows) == list(rows)
    assert csv_rows["bad"]["status"] == "failed" and csv_rows["bad"]["error"] == bad_line
    assert csv_rows["shot0"]["time_per_holder_s"] == (
        "" if rows["shot0"]["time_per_holder_s"] is None else str(rows["shot0"]["time_per_holder_s"]))
    # ``python -m brachiation batch`` ran its client without bpy, so its local workers were
    # forked on Linux (batch.local_start_method)
    meta = json.loads((out / "results.json").read_text())
    assert meta["client_bpy"] is False
    assert meta["start_method"] == ("fork" if sys.platform.startswith("linux") else "spawn")
    # the progress line
    assert "brachiation: batch: 7/7 done" not in proc.stderr  # one failed
    assert "6/7 done, 1 failed, 0 running, 0 queued" in proc.stderr, proc.stderr


def test_rerun_skips_finished_jobs_and_killed_workers_are_retried(six):
    """Rerun after editing shot5's spec and deleting shot0's .blend: shot0, shot5 and the failed
    job run again, shot1-4 are skipped (files untouched).  During the rerun the worker process
    running shot0 is killed, and shot5's bake process: both are retried and complete with the
    reference figures; nothing partial is left."""
    base, out, refs = six["base"], six["out"], six["refs"]
    before = {n: (out / f"{n}.blend").stat().st_mtime_ns for n in refs}
    hashes = {n: r["input_hash"] for n, r in _results(out).items()}
    (out / "shot0.blend").unlink()
    spec5 = _spec(ANGLES[5])
    spec5["description"] = "edited: the same motion, other bytes"
    (base / "shot5.json").write_text(json.dumps(spec5))

    proc = subprocess.Popen([sys.executable, "-m", "brachiation", "batch", "--jobs",
                             str(base / "jobs.json"), "--out", str(out), "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL, env=_env())
    tmp = out / batch.TMP_DIR
    killed = {}
    deadline = time.monotonic() + 120
    while len(killed) < 2 and time.monotonic() < deadline and proc.poll() is None:
        for name, what in (("shot0", "worker_pid"), ("shot5", "bake_pid")):
            if name in killed:
                continue
            for attempt in tmp.glob(f"{name}.a1-*/attempt.json") if tmp.is_dir() else ():
                try:
                    info = json.loads(attempt.read_text())
                except ValueError:
                    continue  # being written
                if what == "worker_pid":
                    info["signals"] = _signal_masks(info[what])
                os.kill(info[what], signal.SIGKILL)
                killed[name] = info
        time.sleep(0.05)
    stdout, stderr = proc.communicate(timeout=300)
    assert set(killed) == {"shot0", "shot5"}, (killed, stderr)
    assert proc.returncode == batch.EXIT_JOBS_FAILED, stderr
    rows = _results(out)
    assert rows["shot0"]["attempts"] == 2 and "worker" in rows["shot0"]["faults"][0]
    assert rows["shot5"]["attempts"] == 2 and "signal 9" in rows["shot5"]["faults"][0]
    for name in ("shot0", "shot5"):
        assert rows[name]["status"] == "ok", rows[name]
        got = json.loads((out / f"{name}_REPORT.json").read_text())
        assert _figures(got) == _figures(refs[name]), name
    assert rows["shot5"]["input_hash"] != hashes["shot5"]
    assert rows["shot0"]["input_hash"] == hashes["shot0"]
    for n in ("shot1", "shot2", "shot3", "shot4"):  # skipped: not baked again
        assert (out / f"{n}.blend").stat().st_mtime_ns == before[n]
        assert rows[n]["attempts"] == 1 and "faults" not in rows[n]
    assert (out / "shot5.blend").stat().st_mtime_ns != before["shot5"]
    assert "3 of 7 jobs to bake (4 unchanged and complete: skipped)" in stdout
    assert rows["bad"]["status"] == "failed"
    # the killed worker's bake died with it (no orphan writing on)
    assert not _alive(killed["shot0"]["bake_pid"])
    # that worker (forked on Linux) had a worker's signals, not the client's handlers: SIGINT
    # ignored, SIGTERM neither caught nor ignored (it ends the process)
    masks = killed["shot0"]["signals"]
    if masks is not None:
        ignored, caught = masks
        assert signal.SIGINT in ignored and signal.SIGTERM not in ignored | caught, masks
    _assert_clean(out, [f"shot{i}" for i in range(6)], render={"shot0"})


def test_best_of_three_high_level_seeds(tmp_path):
    """``policy: best`` keeps the seed with the most holders grasped, then the least time per
    holder (the first listed on a tie); the row lists each seed's figures (from its REPORT.json,
    as report_figures reads it: checked against the one-by-one bakes above)."""
    # the paper's single swing with the optimiser's default search for one forward swing
    # (tests/blender/test_highlevel_bake.py: every seed grasps in a few seconds; a smaller
    # search grasps on some machines only); one rollout thread per worker (2 cores).  The seeds
    # grasp at different times (1.000, 0.978 and 0.968 s for seeds 2, 0, 1 on the development
    # machine), so the time rule decides; whatever they give, the rule is checked on it.
    spec = {"holders": [[0.0, 0.0], [0.9, 0.0]],
            "start": {"holding_arm_angle_deg": -40.0, "joint_angles_deg": [180.0, 0.0]},
            "controller": {"type": "high", "max_forward_swings": 1, "time_budget_s": 120.0,
                           "swing_retries": 2, "threads": 1},
            "fps": 24, "frame_start": 1, "frame_end": 49}
    (tmp_path / "high.json").write_text(json.dumps(spec))
    seeds = [2, 0, 1]
    (tmp_path / "jobs.json").write_text(json.dumps({"jobs": [
        {"name": "pick", "spec": "high.json", "controller": "high", "seeds": seeds,
         "policy": "best"}]}))
    out = tmp_path / "out"
    proc = _batch(tmp_path / "jobs.json", out)
    assert proc.returncode == 0, proc.stderr
    pick = _results(out)["pick"]
    cands = {c["seed"]: c for c in pick["candidates"]}
    assert [c["seed"] for c in pick["candidates"]] == seeds
    assert all(c["status"] == "ok" for c in cands.values()), cands

    def rank(s):
        tph = cands[s]["time_per_holder_s"]
        return (-len(cands[s]["holders_reached"]), float("inf") if tph is None else tph,
                seeds.index(s))
    want = min(seeds, key=rank)
    assert pick["seed"] == want
    chosen = json.loads((out / "pick_REPORT.json").read_text())
    assert chosen["high"]["seed"] == want
    fig = batch.report_figures(chosen)
    assert fig["holders_reached"] == cands[want]["holders_reached"] == pick["holders_reached"]
    assert fig["time_per_holder_s"] == cands[want]["time_per_holder_s"]
    assert chosen["inputs"]["spec_derived"] == {"seed": want}
    assert chosen["inputs"]["spec"] == str(tmp_path / "high.json")
    _assert_clean(out, ["pick"])


def _png_pixels(data: bytes):
    """(width, height, set of RGB colours) of an 8-bit RGB PNG without interlace or filters
    (what batch.png_bytes writes)."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, size = 8, b"", None
    while pos < len(data):
        n, tag = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        assert zlib.crc32(tag + body) & 0xFFFFFFFF == struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])[0]
        if tag == b"IHDR":
            size = struct.unpack(">IIBBBBB", body)
        elif tag == b"IDAT":
            idat += body
        pos += 12 + n
    w, h, depth, ctype = size[:4]
    assert (depth, ctype) == (8, 2)
    raw = zlib.decompress(idat)
    assert len(raw) == h * (1 + 3 * w)
    colours = set()
    for y in range(h):
        row = raw[y * (1 + 3 * w) + 1:(y + 1) * (1 + 3 * w)]
        colours |= {tuple(row[i:i + 3]) for i in range(0, len(row), 3)}
    return w, h, colours


def test_sweep_expands_the_grid_and_plots_success_and_time(tmp_path):
    """body_scale x spacing_m over the short mid-level clip: one bake per grid point, the
    derived spec in each (the scaled body, the spaced holders), and the plot's cells coloured
    by the measured outcome."""
    (tmp_path / "base.json").write_text(json.dumps(_spec(-50.0)))
    (tmp_path / "sweep.json").write_text(json.dumps({
        "name": "g", "spec": "base.json", "controller": "mid",
        "grid": {"body_scale": [1.0, 1.15], "spacing_m": [0.85]}}))
    out = tmp_path / "out"
    proc = _run("batch", "--sweep", tmp_path / "sweep.json", "--out", out, "--workers", 2)
    assert proc.returncode in (0, batch.EXIT_JOBS_FAILED), proc.stderr
    rows = _results(out)
    assert list(rows) == ["g-body_scale1-spacing_m0.85", "g-body_scale1.15-spacing_m0.85"]
    for (name, row), scale in zip(rows.items(), (1.0, 1.15)):
        assert row["status"] == "ok" and row["grid"] == {"body_scale": scale, "spacing_m": 0.85}
        report = json.loads((out / f"{name}_REPORT.json").read_text())
        assert report["model"]["primate"]["arm_length_m"] == pytest.approx(0.6 * scale, rel=1e-6)
        assert report["model"]["primate"]["arm_mass_kg"] == pytest.approx(0.8 * scale ** 3, rel=1e-6)
        xs = [p[0] for p in report["model"]["holders"]["positions_m"]]
        assert xs == pytest.approx([0.85 * i for i in range(6)], abs=1e-6)
        assert report["inputs"]["spec"] == str(tmp_path / "base.json")
    w, h, colours = _png_pixels((out / "sweep.png").read_bytes())
    assert w > 300 and h > 100
    success = [r for r in rows.values() if r["grasp_success"]]
    green, none = (55, 175, 55), (235, 235, 235)  # success 1/1 and 0/1 cells
    assert (green in colours) == bool(success)
    assert (none in colours) == (len(success) < len(rows))
    timed = [r for r in rows.values() if r["time_per_holder_s"] is not None]
    assert ((200, 200, 200) in colours) == (len(timed) < len(rows))  # a cell without a time
    assert set(os.listdir(out)) == {"results.json", "results.csv", "sweep.png"} | {
        f"{n}{ext}" for n in rows for ext in (".blend", "_REPORT.json")}


def test_scheduler_option_sends_jobs_to_a_running_cluster(six, tmp_path):
    """The farm setup on loopback: ``dask scheduler`` and one ``dask worker`` started from the
    command line (as the README shows), the batch with ``--scheduler``: the job is baked there,
    with the one-by-one report."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    dask_cli = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [subprocess.Popen(dask_cli + ["--host", "127.0.0.1", "--port", str(port),
                                          "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", f"tcp://127.0.0.1:{port}",
             "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1", "--no-dashboard"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        (tmp_path / "jobs.json").write_text(json.dumps({"jobs": [
            {"name": "farm1", "spec": str(six["base"] / "shot1.json"), "controller": "mid"}]}))
        out = tmp_path / "out"
        proc = _run("batch", "--jobs", tmp_path / "jobs.json", "--out", out,
                    "--scheduler", f"tcp://127.0.0.1:{port}")
        assert proc.returncode == 0, proc.stderr
        assert f"on tcp://127.0.0.1:{port}" in proc.stdout
        row = _results(out)["farm1"]
        assert row["status"] == "ok" and row["attempts"] == 1
        got = json.loads((out / "farm1_REPORT.json").read_text())
        assert _figures(got) == _figures(six["refs"]["shot1"])
        _assert_clean(out, ["farm1"])
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_ctrl_c_stops_cleanly_keeping_finished_jobs(six, tmp_path):
    """SIGINT to the batch's process group (a terminal's Ctrl+C) once a job has finished: exit
    130, the finished jobs' outputs and rows kept, the running bakes killed, nothing partial."""
    names = [f"c{i}" for i in range(3)]
    (tmp_path / "jobs.json").write_text(json.dumps({"jobs": [
        {"name": n, "spec": str(six["base"] / "shot2.json"), "controller": "mid"}
        for n in names]}))
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "brachiation", "batch", "--jobs",
                             str(tmp_path / "jobs.json"), "--out", str(out), "--workers", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL, start_new_session=True, env=_env())
    deadline = time.monotonic() + 120
    bakes = set()
    while time.monotonic() < deadline and proc.poll() is None:
        for attempt in (out / batch.TMP_DIR).glob("*/attempt.json"):
            try:
                bakes.add(json.loads(attempt.read_text())["bake_pid"])
            except (ValueError, OSError):
                pass
        try:
            if any(r["status"] == "ok" for r in _results(out).values()):
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    assert proc.poll() is None, "the batch finished before the interrupt"
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == batch.EXIT_INTERRUPTED, stderr
    assert "Traceback" not in stderr, stderr
    assert stderr.strip().splitlines()[-1].startswith("brachiation: error: interrupted:")
    rows = _results(out)
    finished = [n for n in names if n in rows]
    assert finished and len(finished) < len(names)
    assert all(rows[n]["status"] == "ok" for n in finished)
    for n in finished:
        got = json.loads((out / f"{n}_REPORT.json").read_text())
        assert _figures(got) == _figures(six["refs"]["shot2"])
    _assert_clean(out, finished)
    time.sleep(0.5)
    assert bakes and not any(_alive(pid) for pid in bakes)


def test_bad_jobs_file_fails_before_any_bake_with_the_field_named(tmp_path):
    (tmp_path / "s.json").write_text(json.dumps(_spec(-50.0)))
    cases = [
        ({"jobs": [{"name": "a b", "spec": "s.json"}]}, "jobs[0].name: expected a file-name-safe"),
        ({"jobs": [{"name": "a", "spec": "missing.json"}]}, "jobs[0].spec: no such file"),
        ({"jobs": [{"name": "a", "spec": "s.json", "controller": "fast"}]},
         "jobs[0].controller: expected one of free, low, mid"),
        ({"jobs": [{"name": "a", "spec": "s.json", "colour": 1}]}, "jobs[0]: unknown field 'colour'"),
        ({"jobs": [{"name": "a", "spec": "s.json"}, {"name": "a", "spec": "s.json"}]},
         "two jobs write a"),
        ({"jobs": [{"name": "a", "spec": "s.json", "controller": "mid", "seeds": [0]}]},
         "jobs[0].seeds: only for the high-level controller"),
        ({"jobs": [{"name": "a", "spec": "s.json", "controller": "high", "seeds": [0, 0],
                    "policy": "best"}]}, "jobs[0].seeds: expected a list of distinct seeds"),
        ({"jobs": [{"name": "a", "spec": "s.json", "controller": "high", "seeds": [0],
                    "policy": "first"}]}, "jobs[0].policy: expected one of all, best"),
        ({"jobs": [{"name": "h", "spec": "s.json", "controller": "high", "seeds": [0],
                    "policy": "best"}, {"name": "h_seed0", "spec": "s.json"}]},
         "two jobs bake h_seed0"),
    ]
    for data, message in cases:
        with pytest.raises(batch.BatchError) as err:
            batch.parse_jobs(data, str(tmp_path), label="jobs")
        assert message in str(err.value), (data, str(err.value))
    rows = batch.parse_jobs({"jobs": [{"name": "h", "spec": "s.json", "controller": "high",
                                       "seeds": [3, 1], "policy": "all"}]}, str(tmp_path))
    assert [r.name for r in rows] == ["h_seed3", "h_seed1"]
    assert [json.loads(r.units[0].spec_text)["controller"]["seed"] for r in rows] == [3, 1]
    assert rows[0].input_hash != rows[1].input_hash
    # the hash follows the bytes, not the path
    (tmp_path / "copy.json").write_bytes((tmp_path / "s.json").read_bytes())
    a, b = (batch.parse_jobs({"jobs": [{"name": "x", "spec": f, "controller": "mid"}]},
                             str(tmp_path))[0].input_hash for f in ("s.json", "copy.json"))
    assert a == b
    # the command: one line, exit 2, nothing run or written
    (tmp_path / "jobs.json").write_text(json.dumps(cases[2][0]))
    proc = _batch(tmp_path / "jobs.json", tmp_path / "out")
    assert proc.returncode == 2 and not (tmp_path / "out").exists()
    assert proc.stderr.strip() == ("brachiation: error: jobs.json.jobs[0].controller: expected "
                                   'one of free, low, mid, high, mid-low, high-low, got "fast"')


def test_the_content_hash_covers_the_character_blend_and_not_where_files_are(tmp_path):
    """A rerun must bake again when the character .blend a spec names changed (its bytes are in
    the hash), and a job whose files moved elsewhere unchanged is still the same job; the same
    for a derived (seeded) spec, which carries the character's path made absolute."""
    def job_folder(name, blend_bytes):
        folder = tmp_path / name
        (folder / "chars").mkdir(parents=True)
        (folder / "chars" / "hero.blend").write_bytes(blend_bytes)
        spec = dict(_spec(-50.0), character={"blend": "chars/hero.blend", "armature": "metarig"})
        (folder / "s.json").write_text(json.dumps(spec))
        (folder / "h.json").write_text(json.dumps(dict(spec, controller={"type": "high"})))
        return batch.parse_jobs({"jobs": [
            {"name": "a", "spec": "s.json", "controller": "mid"},
            {"name": "b", "spec": "h.json", "controller": "high", "seeds": [1, 2], "policy": "all"},
        ]}, str(folder))

    def hashes(rows):
        return [batch._row_hash(r) for r in rows]

    here, moved, edited = (job_folder("x", b"v1"), job_folder("y", b"v1"),
                           job_folder("z", b"v2"))
    assert any(u.spec_text is not None for r in here for u in r.units)  # (derived specs tested)
    assert hashes(here) == hashes(moved)
    assert all(a != b for a, b in zip(hashes(here), hashes(edited)))


def test_local_workers_fork_only_without_bpy(monkeypatch):
    """The rule of batch.local_start_method: fork on Linux when this process has not loaded
    bpy; spawn with bpy loaded (``blender --command brachiation batch``), and on macOS and
    Windows."""
    monkeypatch.delitem(sys.modules, "bpy", raising=False)
    monkeypatch.setattr(sys, "platform", "linux")
    assert batch.local_start_method() == "fork"
    for platform in ("darwin", "win32"):
        monkeypatch.setattr(sys, "platform", platform)
        assert batch.local_start_method() == "spawn"
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.setitem(sys.modules, "bpy", type(sys)("bpy"))
    assert batch.local_start_method() == "spawn"


def test_batch_command_client_loads_no_bpy(tmp_path):
    """``python -m brachiation batch`` runs its client without bpy (the bake processes load
    it): checked on the client process itself, stopped on the first line of a bad JOBS.json
    with ``-X importtime``, which lists every module the process imported."""
    (tmp_path / "jobs.json").write_text(json.dumps({"jobs": [{"name": "a b", "spec": "x"}]}))
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "brachiation", "batch",
                           "--jobs", str(tmp_path / "jobs.json"), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=120,
                          stdin=subprocess.DEVNULL, env=_env())
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert lines[-1] == ('brachiation: error: jobs.json.jobs[0].name: expected a file-name-safe '
                         'name (letters, digits, \'.\', \'_\', \'-\'), got "a b"')
    # (``-X importtime`` lists the modules that import statements load: batch.py's own,
    # outputs.py, is there; the old entry point's ``import bpy`` would be)
    imported = {line.split("|")[-1].strip() for line in lines if line.startswith("import time:")}
    assert "brachiation.brachiation_addon.outputs" in imported
    assert not {m for m in imported if m == "bpy" or m.startswith(("bpy.", "_bpy"))}


def test_a_client_with_bpy_loaded_spawns_its_workers(six, tmp_path):
    """A batch whose client has loaded bpy (as ``blender --background --command brachiation
    batch`` has) starts its local workers by spawn and bakes as usual."""
    (tmp_path / "jobs.json").write_text(json.dumps({"jobs": [
        {"name": "withbpy", "spec": str(six["base"] / "shot3.json"), "controller": "mid"}]}))
    out = tmp_path / "out"
    script = ("import io, sys; sys.path.insert(0, sys.argv[1]); import bpy; "
              "from brachiation_addon import batch; "
              "res = batch.run_batch(batch.load_jobs(sys.argv[2]), sys.argv[3], workers=1, "
              "log=lambda *a: None, stream=io.StringIO()); "
              "sys.exit(0 if res['jobs'][0]['status'] == 'ok' else 1)")
    env = dict(_env(), BLENDER_USER_RESOURCES=str(tmp_path / "user"))
    proc = subprocess.run([sys.executable, "-c", script, str(ROOT), str(tmp_path / "jobs.json"),
                           str(out)], capture_output=True, text=True, timeout=300,
                          stdin=subprocess.DEVNULL, env=env)
    assert proc.returncode == 0, proc.stderr
    meta = json.loads((out / "results.json").read_text())
    assert meta["client_bpy"] is True and meta["start_method"] == "spawn"
    got = json.loads((out / "withbpy_REPORT.json").read_text())
    assert _figures(got) == _figures(six["refs"]["shot3"])
    _assert_clean(out, ["withbpy"])
