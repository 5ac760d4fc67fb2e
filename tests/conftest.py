"""Shared pytest setup: persistent JAX compile cache, paths to ../shared/data."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"

# Compiles are slow on 2 cores: reuse them across test runs.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(REPO_ROOT / ".cache" / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")


def shared_path(*parts: str) -> Path:
    """Path under ../shared/data, or skip the test with a clear reason when absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared data not found: {path} (tests read real samples from ../shared/data)")
    return path


@pytest.fixture(scope="session")
def jacquard_dir() -> Path:
    """Folder of the real Jacquard samples (two objects, eight views)."""
    return shared_path("jacquard_samples")


@pytest.fixture(scope="session")
def ggcnn_cornell_weights() -> Path:
    """Real GG-CNN state_dict trained on Cornell."""
    return shared_path("weights", "ggcnn_cornell_epoch23_statedict.pt")
