"""Shared pytest setup: persistent JAX compile cache, paths to ../shared/data."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"

# Compiles are slow on 2 cores: reuse them across test runs.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(REPO_ROOT / ".cache" / "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
# The prediction CLI keeps its programs (hrg_jax.predict.programs): in a folder of this session
# only, so every run of the suite traces its predictions afresh at least once.
if "HRG_JAX_PROGRAM_CACHE" not in os.environ:
    import tempfile

    os.environ["HRG_JAX_PROGRAM_CACHE"] = tempfile.mkdtemp(prefix="hrg-jax-programs-")

# Faster compiles for every program the tests compile (this process and the CLIs it starts):
# LLVM at -O1 instead of -O2 and XLA:CPU's fast-compile preset. The same computation; last bits may
# differ from the defaults (a two-process training run's logged losses did), so every program a
# test compares must be compiled with these flags. Cold, alone on the 2-core EPYC: a one-step
# hrgnet_tiny training run 36 -> 23 s at -O1, an MJX oracle rollout 69 -> 56 s and a closed
# loop 82 -> 72 s with the preset beside -O1 (docs/PERFORMANCE.md, "Compile time of the tests").
TEST_XLA_FLAGS = "--xla_backend_optimization_level=1 --xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_COMPILE"
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = " ".join(filter(None, [os.environ.get("XLA_FLAGS", ""), TEST_XLA_FLAGS]))

# The tests are an entry point like the command lines: the same XLA flags (the convolution
# library of this CPU), set before the first jax computation and inherited by the CLIs they start.
from hrg_jax.runtime import configure_xla  # noqa: E402

configure_xla()

# One XLA configuration for every test of a process, whichever test runs first. A CLI's main
# called in-process (evaluate.py's, on a CPU with AVX512-BF16) adds the oneDNN flags when it is
# the first jax computation of its process, and every later test of that process then ran with
# them: on the Zen 5 EPYC, test_predict's preprocessing program, run again under them, aborted
# the process in XLA's oneDNN runtime ("object_pool.h: Check failed: available_.size() ==
# num_created_"). Started here, the backend keeps these flags (enable_onednn then declines, with
# its warning); the CLIs a test starts as processes still choose their own, as a user's do.
import jax  # noqa: E402

jax.devices()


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
def real_cornell_dir() -> Path:
    """Folder of the 20 real Cornell images (folder 01: pcd0100-pcd0119, RGB, depth TIFF, cpos, cneg)."""
    return shared_path("cornell_samples")


@pytest.fixture(scope="session")
def ggcnn_cornell_weights() -> Path:
    """Real GG-CNN state_dict trained on Cornell."""
    return shared_path("weights", "ggcnn_cornell_epoch23_statedict.pt")


@pytest.fixture(scope="session")
def converted_ggcnn(ggcnn_cornell_weights: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The real Cornell GG-CNN weights converted with the CLI (defaults: Cornell, 300 px)."""
    out = tmp_path_factory.mktemp("ggcnn") / "model"
    subprocess.run([sys.executable, "-m", "hrg_jax.convert", str(ggcnn_cornell_weights), "--model", "ggcnn",
                    "--input", "d", "--out", str(out)], check=True, cwd=REPO_ROOT, capture_output=True)
    return out


def exported_params(workdir: Path) -> list:
    """The leaves of an exported model's variables (workdir or model directory) as numpy arrays."""
    import jax
    import numpy as np

    from hrg_jax import models

    _, _, variables = models.load_variables(workdir)
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(variables)]


def assert_bit_equal(a: list, b: list) -> None:
    """Two lists of arrays are equal bit for bit (dtype, shape and every byte)."""
    import numpy as np

    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert np.array_equal(x.view(np.uint8), y.view(np.uint8)), "parameters differ"


# HRG_TEST_COMPILE_LOG=FILE: every XLA compile (and persistent-cache load) of this process, one
# JSON line each with the test that ran it, for finding what the suite's minutes go to
# (docs/PERFORMANCE.md, "Where the cold suite's minutes go"). The CLIs a test starts are not counted.
_CURRENT_TEST = ["(collection)"]


def _log_compile(event: str, secs: float, **kw: object) -> None:
    if "backend_compile" in event or "cache_retrieval" in event or "jaxpr_trace" in event:
        import json

        line = {"test": _CURRENT_TEST[0], "event": event.rsplit("/", 1)[-1], "secs": round(secs, 3),
                "fun": str(kw.get("fun_name", ""))}
        with open(os.environ["HRG_TEST_COMPILE_LOG"], "a") as f:
            f.write(json.dumps(line) + "\n")


if os.environ.get("HRG_TEST_COMPILE_LOG"):
    import jax.monitoring

    # once a process: the test modules' `from conftest import ...` loads this file a second time
    if not getattr(jax.monitoring, "_hrg_compile_log", False):
        jax.monitoring.register_event_duration_secs_listener(_log_compile)
        jax.monitoring._hrg_compile_log = True


def pytest_runtest_setup(item: pytest.Item) -> None:
    _CURRENT_TEST[0] = item.nodeid  # before its fixtures: a module fixture's compiles count to its first test
