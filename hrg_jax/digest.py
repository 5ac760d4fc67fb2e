"""sha256 digests of files and of the project's source: the keys of the programs kept between
runs (hrg_jax.predict.programs, sim.rollout.compile_rollout), so that any change to a model's
files or to the code makes a new entry instead of a stale answer."""
from __future__ import annotations

import hashlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parents[1]  # the folder holding hrg_jax/ (and sim/ in a checkout)


def update_files(h: Any, root: Path, files: Iterable[Path]) -> None:
    """Feed each file's path relative to ``root`` and its bytes to the hash ``h``, in sorted order."""
    for f in sorted(files):
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        with open(f, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
        h.update(b"\0")


def source_files(packages: Iterable[str] = ("hrg_jax",), root: Path = REPO_ROOT) -> list[Path]:
    """Every Python source file of the packages (folders under ``root``)."""
    return [f for p in packages for f in (root / p).rglob("*.py") if "__pycache__" not in f.parts]


def source_digest(packages: Iterable[str] = ("hrg_jax",), root: Path = REPO_ROOT) -> str:
    """Hex sha256 of the packages' Python source."""
    h = hashlib.sha256()
    update_files(h, root, source_files(packages, root))
    return h.hexdigest()
