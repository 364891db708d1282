"""physics/ imports without Blender: every module, in a fresh interpreter with bpy poisoned."""
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_every_physics_module_imports_without_bpy():
    modules = sorted(p.stem for p in (ROOT / "physics").glob("*.py") if p.stem != "__init__")
    code = ("import importlib, sys; sys.modules['bpy'] = None; sys.path.insert(0, sys.argv[1]); "
            "import physics; [importlib.import_module('physics.' + m) for m in sys.argv[2:]]; "
            "assert sys.modules['bpy'] is None")
    proc = subprocess.run([sys.executable, "-c", code, str(ROOT), *modules], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
