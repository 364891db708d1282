"""The manifest validates with Blender's own tool, without the wheels being downloaded."""
import pathlib
import re
import subprocess
import sys

import bpy

REPO = pathlib.Path(__file__).resolve().parents[2]


def _blender_ext():
    scripts = pathlib.Path(bpy.utils.system_resource('SCRIPTS'))
    return (scripts / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py",
            scripts / "modules" / "_bpy_internal" / "extensions" / "tags.py")


def test_manifest_validates():
    tool, tags = _blender_ext()
    proc = subprocess.run([sys.executable, str(tool), "validate", "--valid-tags", str(tags), str(REPO)],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_manifest_wheels_match_pins():
    manifest = (REPO / "blender_manifest.toml").read_text()
    wheels = re.findall(r'"\./wheels/([^"]+)"', manifest)
    pins = dict(line.split("==") for line in (REPO / "requirements.txt").read_text().splitlines()
                if "==" in line and not line.startswith("#"))
    platforms = {"linux": "linux", "win_amd64": "windows", "macosx": "macos"}
    for dist, pin in (("mujoco_core", pins["mujoco-core"]), ("scipy", pins["scipy"])):
        mine = [w for w in wheels if w.startswith(f"{dist}-")]
        assert len(mine) == 3, mine
        assert all(w.startswith(f"{dist}-{pin}-cp311-cp311-") for w in mine), (mine, pin)
        assert {next(v for k, v in platforms.items() if k in w) for w in mine} == {
            "linux", "windows", "macos"}
    for pattern in ('"/tests/"', '"/bench/"', '"/tools/"', '"/docs/"', '"/.venv*/"', '"__pycache__/"',
                    '".*"', '"/*.zip"', '"*.blend[1-9]"'):
        assert pattern in manifest, pattern
