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
    out = _run("import sys, jax, jaxvm; print(jax.config.read('jax_enable_x64'), 'jaxvm.planning' in sys.modules)")
    assert out.split() == ["False", "False"], out


def test_planning_modules_import_without_changing_jax_config():
    """``jaxvm.planning`` brings optax but no task; the planning CLIs (training.plan, training.trajopt)
    turn on float64 only inside their ``main``."""
    out = _run("import sys, jax; from jaxvm import planning; import training.plan, training.trajopt; "
               "print(jax.config.read('jax_enable_x64'), 'optax' in sys.modules)")
    assert out.split() == ["False", "True"], out
