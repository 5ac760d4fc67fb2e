"""Several processes on jax.distributed (localhost, one CPU device each) against one process.

Training: two `train.py` processes equal one process on 2 virtual devices bit for bit; they
write one checkpoint together; a process killed mid-run stops its peer within the heartbeat
bound, and restarting both resumes to the same bits. Sweeps: two `sim.sweep` processes write
one summary equal to the single-process one. An unreachable coordinator fails in seconds.
"""
from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import TEST_XLA_FLAGS, assert_bit_equal, exported_params

REPO = Path(__file__).resolve().parents[1]
TIMEOUT_S = 240  # any process of these tests: killed beyond this
HEARTBEAT_S = 5  # a dead peer is noticed within this (plus the poll interval)
TIMING = {"images_per_s", "wall_s"}  # metrics.csv columns that measure speed, not results


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 24-image built-in dataset of tests/test_train.py (48 px)."""
    from hrg_jax.data import synthetic

    out = tmp_path_factory.mktemp("synthetic") / "set"
    return synthetic.generate(out, 24, seed=0, rc=synthetic.RenderConfig(size=48), progress=False, workers=1)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_") or k.startswith("JAX_COMPILATION")}
    env.setdefault("JAX_COMPILATION_CACHE_DIR", str(REPO / ".cache" / "jax"))
    # No virtual devices or convolution routing from this process; the tests' LLVM level always,
    # so that every program a test compares is compiled alike.
    env["XLA_FLAGS"] = " ".join(filter(None, [TEST_XLA_FLAGS, extra.pop("XLA_FLAGS", "")]))
    env.update(extra)
    return env


def _train_cmd(data: Path, workdir: Path, *extra: str) -> list[str]:
    return [sys.executable, str(REPO / "train.py"), "--model", "ggcnn", "--data-dir", str(data), "--image-size", "32",
            "--batch-size", "4", "--epochs", "2", "--lr", "1e-3", "--weight-decay", "1e-4", "--workdir",
            str(workdir), "--num-workers", "0", "--max-grasps", "16", "--top-n", "2", *extra]


def _start(cmd: list[str], nproc: int, log_dir: Path, tag: str) -> list[subprocess.Popen]:
    """`cmd` as nproc processes of one jax.distributed job on localhost (logs in log_dir)."""
    port = _free_port()
    procs = []
    for pid in range(nproc):
        env = _env(JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}", JAX_NUM_PROCESSES=str(nproc),
                   JAX_PROCESS_ID=str(pid), HRG_DISTRIBUTED_TIMEOUT="60", HRG_DISTRIBUTED_HEARTBEAT=str(HEARTBEAT_S))
        log = open(log_dir / f"{tag}.{pid}.log", "w")
        procs.append(subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT, cwd=REPO))
        log.close()
    return procs


def _wait(procs: list[subprocess.Popen], log_dir: Path, tag: str, timeout: float = TIMEOUT_S) -> list[int]:
    """Exit codes of all processes; kills every one still running after `timeout` s."""
    end = time.monotonic() + timeout
    try:
        return [p.wait(timeout=max(end - time.monotonic(), 0.1)) for p in procs]
    except subprocess.TimeoutExpired:
        raise AssertionError(f"{tag}: still running after {timeout} s:\n{_logs(log_dir, tag)}") from None
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


def _logs(log_dir: Path, tag: str) -> str:
    return "\n".join(f"--- {f.name}\n{f.read_text()[-3000:]}" for f in sorted(log_dir.glob(f"{tag}.*.log")))


def _run(cmd: list[str], nproc: int, log_dir: Path, tag: str) -> None:
    codes = _wait(_start(cmd, nproc, log_dir, tag), log_dir, tag)
    assert codes == [0] * nproc, f"{tag}: exit codes {codes}\n{_logs(log_dir, tag)}"


def _metrics(workdir: Path) -> list[dict[str, str]]:
    with open(workdir / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def single(tiny_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The reference: one process, 2 virtual CPU devices, same seed and flags."""
    workdir = tmp_path_factory.mktemp("single") / "run"
    env = _env(XLA_FLAGS="--xla_force_host_platform_device_count=2")
    res = subprocess.run(_train_cmd(tiny_data, workdir), env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
    assert "2 device(s), 1 process(es)" in res.stdout
    return workdir


def test_two_processes_train_like_one_process_on_two_devices(tiny_data: Path, single: Path, tmp_path: Path) -> None:
    """Same parameters and metrics.csv, bit for bit; one checkpoint per step, written together."""
    workdir = tmp_path / "run"
    _run(_train_cmd(tiny_data, workdir), 2, tmp_path, "train")
    assert "2 device(s), 2 process(es)" in (tmp_path / "train.0.log").read_text()
    assert_bit_equal(exported_params(single), exported_params(workdir))
    assert _metrics(workdir) == _metrics(single) and len(_metrics(workdir)) == 2
    steps = sorted(p.name for p in (workdir / "checkpoints").iterdir())
    assert steps == ["10", "5"]  # no tmp dirs left, one folder per step for both processes
    for step in steps:
        assert (workdir / "checkpoints" / step / "commit_success.txt").is_file() or \
            (workdir / "checkpoints" / step / "_CHECKPOINT_METADATA").is_file()
    assert json.loads((workdir / "model.json").read_text())["model"] == "ggcnn"


def test_killed_process_stops_its_peer_and_both_resume_bit_exact(tiny_data: Path, single: Path,
                                                               tmp_path: Path) -> None:
    """SIGKILL process 1 mid-run: process 0 exits with an error within the heartbeat bound; a
    restart of both resumes from the last complete checkpoint and ends on the same bits."""
    workdir = tmp_path / "run"
    cmd = _train_cmd(tiny_data, workdir, "--checkpoint-every", "1")
    procs = _start(cmd, 2, tmp_path, "killed")
    try:
        end = time.monotonic() + TIMEOUT_S
        ckpts = workdir / "checkpoints"
        while not (ckpts.is_dir() and any(p.name.isdigit() and int(p.name) >= 3 for p in ckpts.iterdir())):
            assert time.monotonic() < end and all(p.poll() is None for p in procs), _logs(tmp_path, "killed")
            time.sleep(0.05)
        procs[1].send_signal(signal.SIGKILL)
        killed_at = time.monotonic()
        code = procs[0].wait(timeout=60)
        stopped_s = time.monotonic() - killed_at
    finally:
        _wait(procs, tmp_path, "killed", timeout=1)
    log = (tmp_path / "killed.0.log").read_text()
    assert code != 0 and stopped_s < 4 * HEARTBEAT_S + 10, (code, stopped_s)
    assert "another task died" in log or "Gloo" in log or "Connection closed" in log, log[-3000:]
    _run(cmd, 2, tmp_path, "resumed")
    assert "resuming" in (tmp_path / "resumed.0.log").read_text()
    assert_bit_equal(exported_params(single), exported_params(workdir))


def test_unreachable_coordinator_fails_fast_and_clearly(tiny_data: Path, tmp_path: Path) -> None:
    """Process 1 with no coordinator: a clear error after HRG_DISTRIBUTED_TIMEOUT, no hang."""
    env = _env(JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{_free_port()}", JAX_NUM_PROCESSES="2", JAX_PROCESS_ID="1",
               HRG_DISTRIBUTED_TIMEOUT="3")
    t0 = time.monotonic()
    res = subprocess.run(_train_cmd(tiny_data, tmp_path / "run"), env=env, capture_output=True, text=True, timeout=60)
    assert res.returncode != 0 and time.monotonic() - t0 < 30
    assert "process 1 of 2: the JAX coordinator at 127.0.0.1:" in res.stderr
    assert "cannot be reached after 3 s" in res.stderr


SPEED = {"grasps_per_s", "run_s", "compile_s", "trace_s", "physics_steps_per_s", "export_cache", "processes"}


def test_two_process_native_sweep_writes_one_summary_equal_to_one_process(tmp_path: Path) -> None:
    """`python -m sim.sweep --physics native` as 2 processes: one summary and outcomes.csv
    equal to the single-process sweep of the same seed (each process simulated half)."""
    args = ["--num-envs", "4", "--mode", "oracle", "--physics", "native", "--kinds", "box,sphere", "--objects", "2",
            "--seed", "5"]
    cmd = [sys.executable, "-m", "sim.sweep", *args]
    one = subprocess.run([*cmd, "--out", str(tmp_path / "one")], env=_env(), capture_output=True, text=True,
                         timeout=TIMEOUT_S, cwd=REPO)
    assert one.returncode == 0, one.stderr[-3000:]
    _run([*cmd, "--out", str(tmp_path / "two")], 2, tmp_path, "sweep")
    a = json.loads((tmp_path / "one" / "summary.json").read_text())
    b = json.loads((tmp_path / "two" / "summary.json").read_text())
    assert (a["processes"], b["processes"]) == (1, 2)
    assert {k: v for k, v in a.items() if k not in SPEED} == {k: v for k, v in b.items() if k not in SPEED}
    assert (tmp_path / "one" / "outcomes.csv").read_bytes() == (tmp_path / "two" / "outcomes.csv").read_bytes()
    assert a["num_envs"] == 4
