"""Physics tests run without Blender: the repo root goes on sys.path so ``import physics``
works, and ``bpy`` is poisoned so that any stray ``import bpy`` in physics/ fails loudly.

When the whole suite runs in one process (``pytest tests``), tests/blender is collected first
and has imported the real bpy; poisoning it then would break the bpy tests (the add-on is
re-enabled during them), so the poison is set only if bpy is not loaded.  test_no_bpy.py checks
the bpy-free import in a fresh interpreter either way.
"""
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]

if "bpy" not in sys.modules:
    sys.modules["bpy"] = None  # `import bpy` now raises ImportError
for path in (str(ROOT), str(HERE)):  # HERE: for `import oracle`
    if path not in sys.path:
        sys.path.insert(0, path)
