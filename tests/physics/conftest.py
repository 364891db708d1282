"""Physics tests run without Blender: the repo root goes on sys.path so ``import physics``
works, and ``bpy`` is poisoned so that any stray ``import bpy`` in physics/ fails loudly."""
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]

sys.modules["bpy"] = None  # `import bpy` now raises ImportError
for path in (str(ROOT), str(HERE)):  # HERE: for `import oracle`
    if path not in sys.path:
        sys.path.insert(0, path)
