"""The README's commands run as written: every command's flags parse, and the cheap ones run on
the real samples of ../shared/data, in README order, in a scratch copy of the checkout."""
from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO_ROOT, SHARED_DATA

README = REPO_ROOT / "README.md"
# Commands cheap enough to run here (seconds each on the real samples); every other command's
# flags are parsed by its own argument parser without running it.
RUN = ("hrg_jax.convert", "hrg_jax.predict", "exported/loader.py", "hrg_jax.data.check")
# Run each CLI up to its first parse_args, in one process (imports are paid once): print the
# commands whose flags argparse refused, with its message.
PARSE_ONLY = r"""
import argparse, contextlib, io, json, os, runpy, sys
class Parsed(Exception): pass
original = argparse.ArgumentParser.parse_args
def parse_args(self, args=None, namespace=None):
    original(self, args, namespace)
    raise Parsed
argparse.ArgumentParser.parse_args = parse_args
failed = []
for kind, target, argv in json.loads(sys.stdin.read()):
    env, sys.argv, err = dict(os.environ), [target, *argv], io.StringIO()
    try:
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            runpy.run_module(target, run_name="__main__", alter_sys=True) if kind == "-m" else runpy.run_path(target, run_name="__main__")
        failed.append([target, argv, "no argument parser was reached"])
    except Parsed:
        pass
    except SystemExit:
        failed.append([target, argv, (err.getvalue().strip().splitlines() or ["exit"])[-1]])
    os.environ.clear(); os.environ.update(env)
print(json.dumps(failed))
"""


def readme_commands(text: str) -> list[list[str]]:
    """Every command line of the README's bash blocks (continuations joined, comments dropped)."""
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words:
                commands.append(words)
    return commands


def _target(words: list[str]) -> tuple[str, str, list[str]]:
    """(kind, module or script, arguments) of one README command."""
    if words[0] == "hrg-predict":
        return "-m", "hrg_jax.predict", words[1:]
    assert words[0] == "python", f"README commands start with python, bash or hrg-predict: {words}"
    if words[1] == "-m":
        return "-m", words[2], words[3:]
    return "path", words[1], words[2:]


def test_readme_is_a_users_document() -> None:
    text = README.read_text()
    assert len(text.splitlines()) <= 250
    for banned in ("←", "not rerun", "Not rerun", "issue", "before this fix"):
        assert banned not in text, banned
    quick = re.search(r"## Quick start\n+```bash\n(.*?)```", text, flags=re.S)
    assert quick and [ln.split("#")[0].split() for ln in quick.group(1).strip().splitlines()] == \
        [["bash", "scripts/main.sh"], ["bash", "scripts/test.sh"]]
    for path in re.findall(r"\]\(((?:docs/)[^)#]+)", text):
        assert (REPO_ROOT / path).is_file(), path
    img = re.search(r"!\[[^]]*\]\((docs/img/[^)]+\.png)\)", text)
    assert img, "the README shows a figure from docs/img"


def test_readme_command_flags_parse() -> None:
    commands = readme_commands(README.read_text())
    assert len(commands) > 20
    checks = []
    for words in commands:
        if words[0] == "bash":
            assert (REPO_ROOT / words[1]).is_file(), words
            continue
        kind, target, argv = _target(words)
        if not target.startswith("exported/"):  # written by an earlier command: run below
            checks.append([kind, target, argv])
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT), "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-c", PARSE_ONLY], input=json.dumps(checks), cwd=REPO_ROOT, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    failed = json.loads(r.stdout.strip().splitlines()[-1])
    assert not failed, "README commands whose flags do not parse:\n" + "\n".join(
        f"{t} {' '.join(a)}\n    {why}" for t, a, why in failed)


def test_readme_cheap_commands_run(tmp_path: Path) -> None:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found: {SHARED_DATA} (the README's examples read ../shared/data)")
    # A scratch checkout: the project's code linked in, ../shared beside it, outputs land here.
    work = tmp_path / "main"
    work.mkdir()
    for name in ("hrg_jax", "sim", "benchmarks", "train.py", "evaluate.py"):
        (work / name).symlink_to(REPO_ROOT / name)
    (tmp_path / "shared").symlink_to(SHARED_DATA.parent)
    env = {**os.environ, "PYTHONPATH": str(work)}
    ran = []
    commands = [w for w in readme_commands(README.read_text()) if w[0] != "bash" and _target(w)[1] in RUN
                and "cornell_crops" not in w]  # inspecting all 997 crops: tests/test_data_crops.py does 24
    commands.sort(key=lambda w: _target(w)[1] != "hrg_jax.convert")  # the converted model first
    for words in commands:
        kind, target, argv = _target(words)
        cmd = [sys.executable, *(["-m", target] if kind == "-m" else [target]), *argv]
        r = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"{' '.join(words)}\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
        ran.append(" ".join(words))
    assert any("--export" in c for c in ran) and any("loader.py" in c for c in ran), ran
    assert json.loads((work / "grasps.json").read_text())["images"][0]["grasps"]
    assert json.loads((work / "exported" / "meta.json").read_text())["shape"] == [480, 640]
