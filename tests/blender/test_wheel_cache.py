"""``python -m brachiation`` keeps the extension's extracted wheels between runs
(``__main__._link_wheel_cache``), with Blender's own wheel manager doing the extraction: the
first run extracts into a private folder that becomes the cache entry at exit, later runs link
the entry and the wheel manager finds every wheel in place and writes nothing; an entry is never
partial, a run that did not enable the extension leaves none, two first runs at once leave one."""
import importlib.util
import os
import pathlib
import zipfile

import pytest

from _bpy_internal.extensions import wheel_manager

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture
def main_module(monkeypatch, tmp_path):
    spec = importlib.util.spec_from_file_location("brachiation_entry_point", REPO_ROOT / "__main__.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # (its "__main__" blocks do not run under this name)
    monkeypatch.setenv("BRACHIATION_WHEEL_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(module.atexit, "register", lambda fn: None)  # published by the test
    return module


def _source_tree(tmp_path, version="1.0"):
    """A source tree whose wheels/ holds one small wheel (package ``brachiation_fakewheel``)."""
    src = tmp_path / f"src{version}"
    (src / "wheels").mkdir(parents=True)
    wheel = src / "wheels" / f"brachiation_fakewheel-{version}-py3-none-any.whl"
    info = f"brachiation_fakewheel-{version}.dist-info"
    with zipfile.ZipFile(wheel, "w") as z:
        z.writestr("brachiation_fakewheel/__init__.py", f"VERSION = {version!r}\n")
        z.writestr(f"{info}/METADATA", f"Metadata-Version: 2.1\nName: brachiation-fakewheel\nVersion: {version}\n")
        z.writestr(f"{info}/WHEEL", "Wheel-Version: 1.0\nRoot-Is-Purelib: true\nTag: py3-none-any\n")
        z.writestr(f"{info}/RECORD", f"brachiation_fakewheel/__init__.py,,\n{info}/METADATA,,\n"
                                    f"{info}/WHEEL,,\n{info}/RECORD,,\n")
    return src, wheel


def _blender_sync(user_dir, wheel):
    """What Blender does when the extension is enabled: sync its wheels into extensions/.local."""
    local = os.path.join(user_dir, "extensions", ".local")
    errors = []
    wheel_manager.apply_action(local_dir=local,
                               local_dir_site_packages=os.path.join(local, "lib", "python3.11", "site-packages"),
                               wheel_list=[("brachiation", [str(wheel)])], error_fn=errors.append,
                               remove_error_fn=lambda path, err: errors.append(err), debug=False)
    assert not errors
    return local


def _snapshot(folder):
    return {str(p.relative_to(folder)): (p.stat().st_mtime_ns, p.read_bytes() if p.is_file() else None)
            for p in sorted(pathlib.Path(folder).rglob("*"))}


def _run(module, tmp_path, name, src, wheel, enabled=True):
    """One ``python -m brachiation`` run as far as the wheels go: link, Blender's sync, exit."""
    user = tmp_path / name
    user.mkdir()
    module._WHEEL_CACHE_PENDING.clear()
    module._ENABLED.clear()
    module._link_wheel_cache(str(user), str(src))
    local = _blender_sync(str(user), wheel)
    if enabled:
        module._ENABLED.append("bl_ext.dev.brachiation")
    return user, local


def test_first_run_publishes_later_runs_reuse_without_writing(main_module, tmp_path):
    src, wheel = _source_tree(tmp_path)
    cache = tmp_path / "cache"
    _user, local = _run(main_module, tmp_path, "user1", src, wheel)
    private = os.path.realpath(local)
    assert os.path.islink(local) and os.path.dirname(private) == str(cache)
    assert os.path.basename(private).startswith(".")  # private until the run ends
    main_module._publish_wheel_cache()
    (entry,) = [p for p in cache.iterdir() if not p.name.startswith(".")]
    assert not os.path.exists(private)
    assert (entry / main_module._CACHE_COMPLETE).is_file()
    package = entry / "lib" / "python3.11" / "site-packages" / "brachiation_fakewheel" / "__init__.py"
    assert package.read_text() == "VERSION = '1.0'\n"

    before = _snapshot(entry)
    _user, local = _run(main_module, tmp_path, "user2", src, wheel)
    assert os.path.realpath(local) == str(entry)
    assert not main_module._WHEEL_CACHE_PENDING  # nothing to publish: the entry was used as it is
    assert _snapshot(entry) == before  # Blender's wheel manager found everything in place

    # another wheel (another version) gets its own entry; the first one stays
    src2, wheel2 = _source_tree(tmp_path, "2.0")
    _run(main_module, tmp_path, "user3", src2, wheel2)
    main_module._publish_wheel_cache()
    entries = sorted(p.name for p in cache.iterdir() if not p.name.startswith("."))
    assert len(entries) == 2 and _snapshot(entry) == before


def test_no_partial_entry_and_one_entry_from_two_first_runs(main_module, tmp_path):
    src, wheel = _source_tree(tmp_path)
    cache = tmp_path / "cache"
    _run(main_module, tmp_path, "failed", src, wheel, enabled=False)  # the extension did not enable
    main_module._publish_wheel_cache()
    assert list(cache.iterdir()) == []

    # two first runs at once: each extracts privately, the first to exit publishes
    _user, local_a = _run(main_module, tmp_path, "a", src, wheel)
    pending_a = list(main_module._WHEEL_CACHE_PENDING)
    _user, local_b = _run(main_module, tmp_path, "b", src, wheel)
    assert os.path.realpath(local_a) != os.path.realpath(local_b)
    main_module._WHEEL_CACHE_PENDING[:0] = pending_a
    main_module._publish_wheel_cache()
    (entry,) = list(cache.iterdir())
    assert (entry / main_module._CACHE_COMPLETE).is_file()


def test_cache_off_and_no_wheels_leave_blender_alone(main_module, tmp_path, monkeypatch):
    src, wheel = _source_tree(tmp_path)
    monkeypatch.setenv("BRACHIATION_WHEEL_CACHE", "off")
    user = tmp_path / "user"
    user.mkdir()
    main_module._link_wheel_cache(str(user), str(src))
    assert not (user / "extensions" / ".local").exists()
    monkeypatch.setenv("BRACHIATION_WHEEL_CACHE", str(tmp_path / "cache"))
    bare = tmp_path / "bare"  # a clone before `make build`: no wheels/
    bare.mkdir()
    main_module._link_wheel_cache(str(user), str(bare))
    assert not (user / "extensions" / ".local").exists() and not (tmp_path / "cache").exists()
