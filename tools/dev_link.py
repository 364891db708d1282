"""Make the source tree importable as the package ``brachiation`` inside a venv.

``make setup`` runs this so that ``.venv/bin/python -m brachiation ...`` works from a
checkout: it links ``<venv>/brachiation_dev/brachiation`` to the repository root and adds
``<venv>/brachiation_dev`` to the venv's ``sys.path`` with a ``.pth`` file.
"""
import os
import pathlib
import sys
import sysconfig


def main(venv: str) -> None:
    repo = pathlib.Path(__file__).resolve().parent.parent
    venv_path = pathlib.Path(venv).resolve()
    link_dir = venv_path / "brachiation_dev"
    link_dir.mkdir(exist_ok=True)
    link = link_dir / "brachiation"
    if link.is_symlink() or link.exists():
        link.unlink()
    os.symlink(repo, link, target_is_directory=True)
    site = pathlib.Path(
        sysconfig.get_path("purelib", vars={"base": str(venv_path), "platbase": str(venv_path)})
    )
    (site / "brachiation_dev.pth").write_text(str(link_dir) + "\n")
    print(f"linked {link} -> {repo}")


if __name__ == "__main__":
    main(sys.argv[1])
