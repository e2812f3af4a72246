"""The package structure: ``import jaxvm`` is the engine alone (issue 19, point 4)."""

import subprocess
import sys


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          check=True).stdout


def test_import_jaxvm_imports_neither_optax_nor_a_task():
    """No optimiser library, no task, no training code, not the planning package, and no global
    JAX option turned on."""
    _run("import sys, jaxvm; assert not {'optax', 'envs', 'training'} & set(sys.modules), sorted(sys.modules)")
    out = _run("import sys, jax, jaxvm; print(jax.config.read('jax_enable_x64'), 'jaxvm.planning' in sys.modules, "
               "'jaxvm.sysid' in sys.modules)")
    assert out.split() == ["False", "False", "False"], out


def test_sysid_imports_optax_but_no_task_and_keeps_jax_config():
    """``jaxvm.sysid`` (optax) is imported on demand; its CLI turns on float64 only inside ``main``."""
    out = _run("import sys, jax; from jaxvm.sysid import inertial, record, shooting, fitted, __main__; "
               "print(jax.config.read('jax_enable_x64'), 'optax' in sys.modules, "
               "bool({'envs', 'training'} & set(sys.modules)))")
    assert out.split() == ["False", "True", "False"], out


def test_planning_modules_import_without_changing_jax_config():
    """``jaxvm.planning`` brings optax but no task; the planning CLIs (training.plan, training.trajopt)
    turn on float64 only inside their ``main``."""
    out = _run("import sys, jax; from jaxvm import planning; import training.plan, training.trajopt; "
               "print(jax.config.read('jax_enable_x64'), 'optax' in sys.modules)")
    assert out.split() == ["False", "True"], out


def _private_uses(path):
    """(line, text) of each use of another module's private name in one source file: ``from m import
    _x`` and ``m._x`` where ``m`` is a module of this project imported in that file."""
    import ast

    tree = ast.parse(path.read_text(), str(path))
    modules = {}  # local name -> module path, for imports of project modules
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in PACKAGES:
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    found.append((node.lineno, f"from {node.module} import {alias.name}"))
                else:
                    modules[alias.asname or alias.name] = f"{node.module}.{alias.name}"
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] in PACKAGES:
                    modules[alias.asname or alias.name.split(".")[0]] = alias.name
    # private names this file defines itself (functions, classes, attributes assigned on self)
    own = {n.name for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef))}
    own |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute) and isinstance(n.ctx, ast.Store)}
    own |= {t.id for n in ast.walk(tree) if isinstance(n, (ast.Assign, ast.AnnAssign))
            for t in (n.targets if isinstance(n, ast.Assign) else [n.target]) if isinstance(t, ast.Name)}
    for node in ast.walk(tree):
        if not (isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__")
                and isinstance(node.value, ast.Name)):
            continue
        if node.value.id in modules:
            found.append((node.lineno, f"{node.value.id}.{node.attr}"))
        elif node.value.id not in ("self", "cls") and node.attr not in own | NAMEDTUPLE_API:
            found.append((node.lineno, f"{node.value.id}.{node.attr}"))  # e.g. env._model from another module
    return found


NAMEDTUPLE_API = {"_replace", "_asdict", "_fields", "_make", "_field_defaults"}


PACKAGES = ("jaxvm", "envs", "training", "benchmarks")


def test_no_module_reads_another_modules_private_names():
    """One home per name (issue 19, point 3): a name a second module needs is public where it lives."""
    import pathlib

    root = pathlib.Path(__file__).resolve().parent.parent
    bad = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            bad += [f"{path.relative_to(root)}:{line}: {text}" for line, text in _private_uses(path)]
    assert not bad, "private names used across modules:\n" + "\n".join(bad)


def test_the_private_name_check_can_fail(tmp_path):
    """The check above finds both forms."""
    src = tmp_path / "m.py"
    src.write_text("from jaxvm.integrate import _x\nfrom jaxvm import kinematics\nkinematics._hat(1)\n"
                   "def f(env, s):\n    return env._model(s.params)\n")
    assert [text for _, text in _private_uses(src)] == ["from jaxvm.integrate import _x", "kinematics._hat",
                                                         "env._model"]
