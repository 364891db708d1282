"""Release check: the built extension zip works where only Blender is installed.

``python tools/release_check.py .venv dist/brachiation-<version>-linux_x64.zip`` (``make
release-check``, part of ``make test``):

1. makes a Python environment that has the bpy module but no mujoco and no scipy (a venv whose
   site-packages links every package of ``.venv`` except mujoco, scipy and the development link
   of this source tree), and checks there that neither imports;
2. in that environment, with fresh user resources, installs the zip with Blender's own
   *Install from Disk* (``bpy.ops.extensions.package_install_files``) into the user repository
   and enables it, as an animator would;
3. bakes the demo row (demo/demo_spec.json, six holders) with the mid level and renders its
   preview through the installed extension's command handler (the one ``blender --command
   brachiation`` calls), and checks that mujoco and scipy came from the extension's bundled
   wheels, that the bake grasped every holder of the row and wrote the .blend, the report and
   the preview.

Exit status 0 when all holds; otherwise a line naming what failed.
"""
import json
import os
import pathlib
import shutil
import subprocess
import sys
import sysconfig
import tempfile

REPO = pathlib.Path(__file__).resolve().parent.parent
_LEFT_OUT = ("mujoco", "scipy", "brachiation")  # (lower-case name prefixes in site-packages)


def _site_packages(venv: pathlib.Path) -> pathlib.Path:
    return pathlib.Path(sysconfig.get_path(
        "purelib", vars={"base": str(venv), "platbase": str(venv)}))


def make_env(source_venv: pathlib.Path, dest: pathlib.Path) -> pathlib.Path:
    """A venv at ``dest`` with ``source_venv``'s packages except mujoco and scipy; its python."""
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(dest)], check=True)
    src, dst = _site_packages(source_venv), _site_packages(dest)
    for entry in sorted(src.iterdir()):
        if entry.name.lower().startswith(_LEFT_OUT) or (dst / entry.name).exists():
            continue
        os.symlink(entry, dst / entry.name, target_is_directory=entry.is_dir())
    return dest / "bin" / "python"


def _child(zip_path: str, spec_path: str, out_dir: str) -> int:
    """Runs inside the environment without mujoco / scipy."""
    import importlib.util
    for name in ("mujoco", "scipy"):
        if importlib.util.find_spec(name) is not None:
            print(f"release check: {name} is importable before the install", file=sys.stderr)
            return 1
    import bpy
    repos = {r.module: r for r in bpy.context.preferences.extensions.repos}
    if "user_default" not in repos:
        print(f"release check: no user_default repository ({sorted(repos)})", file=sys.stderr)
        return 1
    result = bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True)
    if result != {'FINISHED'}:
        print(f"release check: Install from Disk gave {result}", file=sys.stderr)
        return 1
    package = "bl_ext.user_default.brachiation"
    if package not in sys.modules or not hasattr(bpy.types.Object, "brachiation"):
        print(f"release check: {package} is not enabled after the install", file=sys.stderr)
        return 1
    # Blender installs an extension's wheels for all extensions together, beside the repositories
    wheel_site = pathlib.Path(repos["user_default"].directory).parent / ".local"
    cli = sys.modules[package + ".brachiation_addon.cli"]
    out = pathlib.Path(out_dir)
    status = cli.handle(["bake", "--spec", spec_path, "--controller", "mid",
                         "--out", str(out / "release.blend"),
                         "--report", str(out / "release_report.json"),
                         "--render", str(out / "release.png")])
    if status != 0:
        print(f"release check: the bake exited {status}", file=sys.stderr)
        return 1
    for name in ("mujoco", "scipy"):
        where = pathlib.Path(sys.modules[name].__file__).resolve()
        if wheel_site.resolve() not in where.parents:
            print(f"release check: {name} came from {where}, not the extension's wheels "
                  f"(under {wheel_site})", file=sys.stderr)
            return 1
    report = json.loads((out / "release_report.json").read_text())
    reached = report["summary"]["holders_reached"]
    row = list(range(1, len(report["model"]["holders"]["positions_m"])))
    if reached != row or not all((out / f).is_file() for f in ("release.blend", "release.png")):
        print(f"release check: the bake grasped {reached}; outputs {sorted(os.listdir(out))}",
              file=sys.stderr)
        return 1
    print(f"release check: installed {os.path.basename(zip_path)} into a bpy "
          f"{bpy.app.version_string} environment without mujoco and scipy; the mid-level bake "
          f"of demo/demo_spec.json grasped holders {reached}, preview rendered; mujoco "
          f"{sys.modules['mujoco'].__version__} and scipy {sys.modules['scipy'].__version__} "
          "from the extension's wheels")
    return 0


def main(argv) -> int:
    if argv[:1] == ["--child"]:
        return _child(*argv[1:4])
    if len(argv) != 2:
        print(__doc__.splitlines()[2], file=sys.stderr)
        return 2
    source_venv, zip_path = pathlib.Path(argv[0]).resolve(), pathlib.Path(argv[1]).resolve()
    if not zip_path.is_file():
        print(f"release check: no {zip_path} (make build makes it)", file=sys.stderr)
        return 1
    work = pathlib.Path(tempfile.mkdtemp(prefix="brachiation_release_check_"))
    try:
        python = make_env(source_venv, work / "env")
        (work / "out").mkdir()
        env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
        env["BLENDER_USER_RESOURCES"] = str(work / "user")  # fresh preferences, no other add-on
        return subprocess.run(
            [str(python), str(pathlib.Path(__file__).resolve()), "--child", str(zip_path),
             str(REPO / "demo" / "demo_spec.json"), str(work / "out")],
            cwd=work, env=env).returncode
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
