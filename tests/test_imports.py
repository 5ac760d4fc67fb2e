"""The house's shape: the project's modules import one way (no cycles, function-level imports
included) and no module, benchmark or entry point uses another module's private (_underscore)
names."""
from __future__ import annotations

import ast
from pathlib import Path

from conftest import REPO_ROOT

PACKAGES = ("hrg_jax", "sim")


def _modules() -> dict[str, Path]:
    """Dotted name -> file of every module of the project's packages."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((REPO_ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(REPO_ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(path: Path, modules: dict[str, Path]) -> list[tuple[str, str | None, int]]:
    """(imported project module, name taken from it or None, line) of every import in a file."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(a.name, None, node.lineno) for a in node.names if a.name in modules]
        elif isinstance(node, ast.ImportFrom) and node.module in modules and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                found.append((sub, None, node.lineno) if sub in modules else (node.module, a.name, node.lineno))
    return found


def test_no_import_cycles() -> None:
    modules = _modules()
    graph = {m: {t for t, _, _ in _imports(p, modules) if t != m} for m, p in modules.items()}
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    cycles: list[list[str]] = []

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycles.append(path[path.index(t):] + [t])
            elif t not in state:
                visit(t, path + [t])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_no_private_names_across_modules() -> None:
    modules = _modules()
    scripts = sorted((REPO_ROOT / "benchmarks").glob("*.py")) + [REPO_ROOT / "train.py", REPO_ROOT / "evaluate.py"]
    used = []
    for path in [*modules.values(), *scripts]:
        tree = ast.parse(path.read_text())
        aliases = {}  # local name -> project module, from `import x.y as z` / `from x import y`
        for t, name, line in _imports(path, modules):
            if name is not None and name.startswith("_"):
                used.append(f"{path.relative_to(REPO_ROOT)}:{line}: from {t} import {name}")
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for a in node.names:
                    if f"{node.module}.{a.name}" in modules:
                        aliases[a.asname or a.name] = f"{node.module}.{a.name}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name in modules and a.asname:
                        aliases[a.asname] = a.name
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases
                    and node.attr.startswith("_") and not node.attr.startswith("__")):
                used.append(f"{path.relative_to(REPO_ROOT)}:{node.lineno}: {node.value.id}.{node.attr}")
    assert not used, "private names used across modules:\n" + "\n".join(used)


def test_models_import_nothing_from_the_data_pipeline() -> None:
    """Models sit beside the data, not above it: the input table both read is hrg_jax.inputs."""
    modules = _modules()
    found = [f"{p.relative_to(REPO_ROOT)}:{line}: {t}" for m, p in modules.items() if m.startswith("hrg_jax.models")
             for t, _, line in _imports(p, modules) if t.startswith("hrg_jax.data")]
    assert not found, "hrg_jax.models imports the data pipeline:\n" + "\n".join(found)


def test_predicting_with_a_depth_model_imports_no_trainer_and_no_simulator(tmp_path: Path) -> None:
    """Load a depth model (an exported directory and a training workdir's checkpoint) and predict
    grasps on a depth frame: neither the trainer, the data pipeline, the evaluator nor MuJoCo is
    imported, and importing hrg_jax left XLA_FLAGS as it was."""
    import json
    import os
    import subprocess
    import sys

    import jax

    from hrg_jax import models
    from hrg_jax.config import TrainConfig
    from hrg_jax.data.preprocess import preprocess_spec
    from hrg_jax.loading import write_preprocess

    module = models.get("ggcnn", input_channels=1)
    variables = jax.tree_util.tree_map(lambda s: jax.numpy.zeros(s.shape, s.dtype),
                                       models.abstract_variables(module, 1))
    record = preprocess_spec("synthetic", "d", 48, "center", 0, 0.004, True)
    models.save(tmp_path / "exported", "ggcnn", 1, variables, input_mode="d", extra={"preprocess": record})
    # A workdir whose only model is a checkpoint (model.json not written yet): its config and the
    # preprocessing record training writes at its start.
    workdir = tmp_path / "run"
    workdir.mkdir()
    cfg = TrainConfig(model="ggcnn", image_size=48, level_depth=True, workdir=str(workdir))
    (workdir / "config.json").write_text(cfg.to_json())
    write_preprocess(workdir, record)
    from hrg_jax.checkpoint import RunCheckpoints
    from hrg_jax.train import init_state, make_optimizer, state_to_tree

    tx = make_optimizer(cfg)
    tree = state_to_tree(init_state(module, tx, jax.random.key(0), 1, 48))
    ckpts = RunCheckpoints(workdir, 1)
    ckpts.save(3, tree, {"step": 3, "data": {}, "history": [], "val": None})
    ckpts.wait()
    ckpts.close()
    code = (
        "import json, os, sys, numpy as np\n"
        "flags = os.environ.get('XLA_FLAGS', '')\n"
        "from hrg_jax.predict import GraspPredictor\n"
        "depth = np.full((60, 80), 0.5, np.float32); depth[20:40, 30:50] = 0.45\n"
        "out = []\n"
        "for path, ckpt in ((sys.argv[1], 'final'), (sys.argv[2], 'latest')):\n"
        "    p = GraspPredictor.load(path, checkpoint=ckpt, precision='float32')\n"
        "    out.append([len(p(depth=depth, top_k=2)), p.protocol.level, p.spec['preprocess'] == json.loads(sys.argv[3])])\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'torch', 'sim')\n"
        "             or m in ('hrg_jax.train', 'hrg_jax.pipeline', 'hrg_jax.evaluate', 'hrg_jax.data.synthetic'))\n"
        "print(json.dumps([out, bad, flags == os.environ.get('XLA_FLAGS', '')]))\n")
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    res = subprocess.run([sys.executable, "-c", code, str(tmp_path / "exported"), str(workdir), json.dumps(record)],
                         capture_output=True, text=True, env=env, cwd=REPO_ROOT)
    assert res.returncode == 0, res.stderr[-3000:]
    out, bad, flags_kept = json.loads(res.stdout.splitlines()[-1])
    assert bad == [] and flags_kept
    assert all(row[1:] == [True, True] and row[0] <= 2 for row in out), out


# The layers, bottom up, as module-level imports (function-level ones load on use): a module may
# not import one of the packages named against its prefix.
LAYERS = {
    "hrg_jax.world": ("hrg_jax.data", "hrg_jax.models", "hrg_jax.loading", "hrg_jax.pipeline", "hrg_jax.train",
                      "hrg_jax.evaluate", "hrg_jax.predict", "hrg_jax.zoo", "sim"),
    "hrg_jax.data": ("hrg_jax.models", "hrg_jax.loading", "hrg_jax.pipeline", "hrg_jax.train", "hrg_jax.evaluate",
                     "hrg_jax.predict", "hrg_jax.zoo", "sim"),
    "hrg_jax.models": ("hrg_jax.data", "hrg_jax.loading", "hrg_jax.pipeline", "hrg_jax.train", "hrg_jax.evaluate",
                       "hrg_jax.predict", "sim"),
    "hrg_jax.shipped": ("hrg_jax.models", "hrg_jax.data", "hrg_jax.loading", "hrg_jax.train", "hrg_jax.evaluate",
                        "hrg_jax.predict", "hrg_jax.zoo", "sim"),
    "hrg_jax.loading": ("hrg_jax.pipeline", "hrg_jax.train", "hrg_jax.evaluate", "hrg_jax.predict", "sim"),
    "hrg_jax.predict": ("hrg_jax.pipeline", "hrg_jax.train", "hrg_jax.evaluate", "hrg_jax.cv", "hrg_jax.ablate", "sim"),
}


def _top_level_imports(path: Path, modules: dict[str, Path]) -> list[tuple[str, int]]:
    found = []
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Import):
            found += [(a.name, node.lineno) for a in node.names if a.name in modules]
        elif isinstance(node, ast.ImportFrom) and node.module in modules and node.level == 0:
            found += [(f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules else node.module, node.lineno)
                      for a in node.names]
    return found


def test_the_layers_import_downwards() -> None:
    """World below data and models, the zoo's table below the model loader, the loading core
    below the predictor and the trainer (the zoo's and the data modules' command lines excepted:
    `__main__` modules are entry points)."""
    modules = _modules()
    wrong = []
    for m, p in modules.items():
        if p.name == "__main__.py":
            continue
        for prefix, banned in LAYERS.items():
            if m == prefix or m.startswith(prefix + "."):
                wrong += [f"{p.relative_to(REPO_ROOT)}:{line}: {t}" for t, line in _top_level_imports(p, modules)
                          if any(t == b or t.startswith(b + ".") for b in banned)]
    assert not wrong, "imports against the layers:\n" + "\n".join(wrong)
