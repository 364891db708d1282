"""Issue 14, defects 1-4: nothing lost, nothing written where it should not be.

An output that is an input is refused (real paths and file identity); ``--render`` writes the
preview only (the file's compositor and File Output nodes, its sequencer and multiview are out
of the way for the render and as they were in OUT.blend); the outputs replace the old ones all
together or not at all; SIGINT / SIGTERM end with one line, the old outputs intact, no
temporary file, exit status 130 / 143.  Each test compares the files' bytes and mtimes and lists
the folders."""
import copy
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import bpy
import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
DEMO_SPEC = REPO_ROOT / "demo" / "low_spec.json"
SHORT_FRAME_END = 41


@pytest.fixture
def short_spec():
    with open(DEMO_SPEC, encoding="utf-8") as handle:
        spec = json.load(handle)
    spec["frame_end"] = SHORT_FRAME_END
    return spec


def _state(paths):
    """{name: (bytes, mtime_ns)} of the files that exist."""
    return {str(p): (p.read_bytes(), p.stat().st_mtime_ns) for p in map(pathlib.Path, paths)
            if p.exists()}


def _old_outputs(folder):
    """Old OUT.blend, REPORT.json and PNG with known contents in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    files = {"out": folder / "o.blend", "report": folder / "r.json", "render": folder / "p.png"}
    for name, path in files.items():
        path.write_bytes(f"old {name}\n".encode())
    return files


@pytest.fixture
def baked_blend(tmp_path, short_spec, write_json, run_cli):
    """A baked .blend of the short low-level demo (in tmp_path/in)."""
    folder = tmp_path / "in"
    folder.mkdir()
    blend = folder / "in.blend"
    rc, _, err = run_cli("bake", "--spec", write_json("base_spec.json", short_spec),
                         "--out", blend, "--report", folder / "base_report.json")
    assert rc == 0, err
    return blend


# -- defect 1: an output is never an input -----------------------------------------------------
def test_output_that_is_an_input_is_refused(tmp_path, short_spec, baked_blend, write_json,
                                            run_cli, error_line):
    spec = pathlib.Path(write_json("spec.json", short_spec))
    refine = pathlib.Path(write_json("refine.json", {"edits": [{"hand": "L", "key": 0,
                                                                "add_nm": 1.0}]}))
    (tmp_path / "link.blend").symlink_to(baked_blend)
    os.link(baked_blend, tmp_path / "hard.blend")
    (tmp_path / "link_spec.json").symlink_to(spec)
    (tmp_path / "p.png").symlink_to(tmp_path / "r.json")
    (tmp_path / "r.json").write_text("{}")
    out, report = tmp_path / "o.blend", tmp_path / "r2.json"
    cases = [
        (["--spec", spec, "--out", out, "--report", spec], f"--report {spec}: is the input --spec"),
        (["--spec", spec, "--out", out, "--report", tmp_path / "link_spec.json"], "is the input --spec"),
        (["--spec", spec, "--controller", "mid-low", "--refine", refine, "--out", out,
          "--report", refine], f"--report {refine}: is the input --refine"),
        (["--blend", tmp_path / "link.blend", "--out", baked_blend, "--report", report],
         f"--out {baked_blend}: is the input --blend {tmp_path / 'link.blend'}"),
        ([tmp_path / "hard.blend", "--out", baked_blend, "--report", report],
         "is the input --blend"),
        ([baked_blend, "--out", tmp_path / "hard.blend", "--report", report],
         "is the input --blend"),
        (["--spec", spec, "--out", out, "--report", tmp_path / "r.json", "--render", tmp_path / "p.png"],
         "are the same file: every output needs its own file"),
    ]
    watched = [spec, refine, baked_blend, tmp_path / "r.json"]
    before = _state(watched)
    listing = sorted(os.listdir(tmp_path))
    for argv, words in cases:
        rc, _, err = run_cli("bake", *argv)
        assert rc == 2 and words in error_line(err), (argv, err)
    assert _state(watched) == before
    assert sorted(os.listdir(tmp_path)) == listing


# -- defect 2: --render writes the preview and nothing else --------------------------------------
def _add_file_output_node(scene, directory):
    """A compositor whose File Output node writes the render layer into ``directory``
    (Blender 5: a compositing node group; 4.x: the scene's node tree)."""
    if hasattr(scene, "compositing_node_group"):
        tree = bpy.data.node_groups.new("Leaky compositor", "CompositorNodeTree")
        scene.compositing_node_group = tree
        node = tree.nodes.new("CompositorNodeOutputFile")
        node.directory = str(directory) + os.sep
        node.file_name = "leak"
        if not len(node.inputs) or node.inputs[0].name == "":
            node.file_output_items.new('RGBA', "Image")
    else:
        scene.use_nodes = True
        tree = scene.node_tree
        node = tree.nodes.new("CompositorNodeOutputFile")
        node.base_path = str(directory) + os.sep
    layers = tree.nodes.new("CompositorNodeRLayers")
    tree.links.new(layers.outputs["Image"], node.inputs[0])
    return node.name


def _file_output_path(scene, name):
    tree = scene.compositing_node_group if hasattr(scene, "compositing_node_group") else scene.node_tree
    node = tree.nodes[name]
    return node.directory if hasattr(node, "directory") else node.base_path


def test_render_runs_neither_compositor_nor_multiview(tmp_path, baked_blend, run_cli):
    elsewhere = tmp_path / "elsewhere"
    bpy.ops.wm.open_mainfile(filepath=str(baked_blend))
    scene = bpy.context.scene
    node = _add_file_output_node(scene, elsewhere)
    scene.render.use_compositing = True
    scene.render.use_multiview = True
    scene.render.views_format = 'STEREO_3D'
    scene.render.image_settings.views_format = 'INDIVIDUAL'  # would write p_L.png, p_R.png
    leaky = tmp_path / "in" / "leaky.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(leaky))
    before = sorted(os.listdir(tmp_path))

    out_dir = tmp_path / "o"
    rc, _, err = run_cli("bake", leaky, "--controller", "low", "--out", out_dir / "o.blend",
                         "--report", out_dir / "r.json", "--render", out_dir / "p.png",
                         "--preview-samples", "3")
    assert rc == 0, err
    assert sorted(os.listdir(out_dir)) == ["o.blend", "p.png", "r.json"]
    assert sorted(os.listdir(tmp_path)) == sorted(before + ["o"])  # no `elsewhere`
    assert not elsewhere.exists()
    assert (out_dir / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # OUT.blend keeps the file's compositor and views as they were
    bpy.ops.wm.open_mainfile(filepath=str(out_dir / "o.blend"))
    scene = bpy.context.scene
    assert scene.render.use_compositing and scene.render.use_multiview
    assert scene.render.image_settings.views_format == 'INDIVIDUAL'
    assert _file_output_path(scene, node) == str(elsewhere) + os.sep


# -- defect 3: all outputs or none ------------------------------------------------------------------
def _chattr(flag, path):
    return subprocess.run(["chattr", flag, str(path)], capture_output=True).returncode == 0


def test_outputs_replace_all_or_none(tmp_path, short_spec, write_json, run_cli, error_line):
    """OUT.blend cannot be replaced (an immutable file): REPORT.json and the PNG keep their old
    contents, no temporary file stays; exit 2 naming --out."""
    spec = write_json("spec.json", short_spec)
    old = _old_outputs(tmp_path / "o")
    if not _chattr("+i", old["out"]):
        pytest.skip("chattr +i (an immutable file) is not available here")
    try:
        before = _state(old.values())
        rc, _, err = run_cli("bake", "--spec", spec, "--out", old["out"], "--report", old["report"],
                             "--render", old["render"], "--preview-samples", "2")
    finally:
        _chattr("-i", old["out"])
    assert rc == 2, err
    assert f"--out {old['out']}: cannot put the new file in place" in error_line(err)
    assert "no output was replaced" in err
    assert _state(old.values()) == before
    assert sorted(os.listdir(tmp_path / "o")) == ["o.blend", "p.png", "r.json"]


def test_output_set_rolls_back_when_a_move_fails(mods, tmp_path):
    """OutputSet.commit: the second of three outputs cannot be replaced; the first is put
    back as it was, the third untouched, the temporary files removed."""
    old = _old_outputs(tmp_path)
    if not _chattr("+i", old["report"]):
        pytest.skip("chattr +i (an immutable file) is not available here")
    try:
        before = _state(old.values())
        with mods.outputs.OutputSet() as outputs:
            for key, suffix in (("out", ".blend"), ("report", ".json"), ("render", ".png")):
                pathlib.Path(outputs.add(str(old[key]), suffix, f"--{key}")).write_text("new")
            with pytest.raises(mods.errors.BrachiationError, match="--report .*no output was replaced"):
                outputs.commit()
    finally:
        _chattr("-i", old["report"])
    assert _state(old.values()) == before
    assert sorted(os.listdir(tmp_path)) == ["o.blend", "p.png", "r.json"]
    # and without the obstacle every output is replaced, nothing else left
    with mods.outputs.OutputSet() as outputs:
        for key, suffix in (("out", ".blend"), ("report", ".json")):
            pathlib.Path(outputs.add(str(old[key]), suffix)).write_text(f"new {key}")
        outputs.commit()
    assert old["out"].read_text() == "new out" and old["report"].read_text() == "new report"
    assert old["render"].read_text() == "old render\n"
    assert sorted(os.listdir(tmp_path)) == ["o.blend", "p.png", "r.json"]


# -- defect 4: SIGINT / SIGTERM -------------------------------------------------------------------
# Loaded by the bake process (``sitecustomize``: Python imports it at start-up) when a test asks
# for a pause: the process stops at one point of writing its outputs, touches READY and waits there
# for the test's signal, so that the signal lands in that phase however loaded the machine is.
#   writing:    the .blend and the preview are written (hidden files), the report is being written;
#               signals are not held back, the handler interrupts the wait.
#   committing: the second move into place (one new output is in place already); SIGINT / SIGTERM
#               must be held back there (READY.held notes that the signal arrived and the commit
#               went on), and the commit must roll back.
_PAUSE_HOOK = '''
import os, signal, time
_phase, _folder, _ready = os.environ["BRACHIATION_TEST_PAUSE"].split(os.pathsep)

def _hidden():
    return [n for n in os.listdir(_folder) if n.startswith(".")] if os.path.isdir(_folder) else []

def _wait(until):
    open(_ready, "w").close()
    deadline = time.monotonic() + 60
    while not until() and time.monotonic() < deadline:
        time.sleep(0.01)

if _phase == "writing":
    _fdopen = os.fdopen
    def fdopen(fd, *args, **kwargs):
        if not os.path.exists(_ready) and _hidden():
            _wait(lambda: False)
        return _fdopen(fd, *args, **kwargs)
    os.fdopen = fdopen
else:
    _replace = os.replace
    _placed = []
    def replace(src, dst, *args, **kwargs):
        if (os.path.dirname(os.path.abspath(src)) == _folder and os.path.basename(src).startswith(".")
                and not os.path.basename(dst).startswith(".")):
            if len(_placed) == 1 and not os.path.exists(_ready):  # one new output already in place
                got = []
                saved = {n: signal.getsignal(n) for n in (signal.SIGINT, signal.SIGTERM)}
                def note(n, frame):  # then the handler in place: the commit's must only note it
                    got.append(n)
                    if callable(saved[n]):
                        saved[n](n, frame)
                for n in saved:
                    signal.signal(n, note)
                try:
                    _wait(lambda: bool(got))
                finally:
                    for n, handler in saved.items():
                        signal.signal(n, handler)
                if got:  # it arrived and the commit went on: held back, note it for the test
                    open(_ready + ".held", "w").close()
            _placed.append(dst)
        return _replace(src, dst, *args, **kwargs)
    os.replace = replace
'''


def _command(tmp_path, argv, pause=None):
    """The command line in a fresh process; ``pause``: (phase, folder, ready file), see above."""
    link_parent = tmp_path / "src"
    link_parent.mkdir(exist_ok=True)
    if not (link_parent / "brachiation").exists():
        os.symlink(REPO_ROOT, link_parent / "brachiation", target_is_directory=True)
    env = dict(os.environ, PYTHONPATH=str(link_parent))
    env.pop("BLENDER_USER_RESOURCES", None)
    if pause is not None:
        (link_parent / "sitecustomize.py").write_text(_PAUSE_HOOK)
        env["BRACHIATION_TEST_PAUSE"] = os.pathsep.join(map(str, pause))
    return subprocess.Popen([sys.executable, "-m", "brachiation", *map(str, argv)], cwd=tmp_path,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _catches_sigterm(pid):
    """True once process ``pid`` has a handler for SIGTERM (Linux: /proc/PID/status SigCgt);
    Python itself handles only SIGINT, so this is __main__.py's first statement done."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as handle:
            caught = next(line for line in handle if line.startswith("SigCgt:"))
    except (OSError, StopIteration):
        return False
    return bool(int(caught.split()[1], 16) & (1 << (int(signal.SIGTERM) - 1)))


def _hidden(folder):
    return [n for n in os.listdir(folder) if n.startswith(".")]


@pytest.mark.parametrize("signum, when", [
    (signal.SIGINT, "start"),        # while bpy loads (within the first half second)
    (signal.SIGTERM, "writing"),     # while the outputs are written (temporary files exist)
    (signal.SIGINT, "writing"),
    (signal.SIGTERM, "committing"),  # while they are moved into place (the commit rolls back)
])
def test_interrupt_leaves_old_outputs_and_no_temporary_file(tmp_path, short_spec, write_json,
                                                           error_line, signum, when):
    spec = dict(copy.deepcopy(short_spec), frame_end=97)  # 4 s
    spec_path = write_json("spec.json", spec)
    out_dir = tmp_path / "o"
    old = _old_outputs(out_dir)
    before = _state(old.values())
    ready = tmp_path / "ready"
    proc = _command(tmp_path, ["bake", "--spec", spec_path, "--out", old["out"],
                               "--report", old["report"], "--render", old["render"]],
                    pause=None if when == "start" else (when, out_dir, ready))
    try:
        if when == "start":  # as soon as __main__ runs (its handler for SIGTERM is in place)
            deadline = time.monotonic() + 30
            while not _catches_sigterm(proc.pid) and time.monotonic() < deadline:
                time.sleep(0.001)
        else:  # the process waits at that point for the signal (_PAUSE_HOOK)
            deadline = time.monotonic() + 300
            while not ready.exists() and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            assert ready.exists(), f"the bake never reached the {when} phase: {proc.poll()}"
            assert _hidden(out_dir), "no temporary output exists at that point"
        proc.send_signal(signum)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    if when == "committing":
        assert (tmp_path / "ready.held").exists(), "the signal was not held back during the commit"
    assert proc.returncode == 128 + int(signum), stderr
    assert error_line(stderr) == "brachiation: error: interrupted"
    assert _state(old.values()) == before
    assert sorted(os.listdir(out_dir)) == ["o.blend", "p.png", "r.json"]
