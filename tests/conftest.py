"""Validation tests run in float64 (DESIGN.md conventions).

The test session shares one persistent compilation cache, a fresh directory per session: the
workers and the subprocesses that tests start (README blocks, CLIs) inherit it through
``JAX_COMPILATION_CACHE_DIR``, so a program that several tests compile is compiled once. A size
bound (``JAX_COMPILATION_CACHE_MAX_SIZE``) turns on JAX's file lock around every read and write of the
cache: without it an entry is written in place, and a process that reads it mid-write gets a
truncated executable.
"""

import atexit
import functools
import gc
import os
import shutil
import tempfile

# validation programs are small and compiled once: LLVM's expensive passes cost compile time
# (about 15 % of the suite's CPU time) and buy nothing measurable here, and XLA:CPU's MLIR fusion
# emitters compile the many small fusions of the dense dynamics about twice as slowly as the
# classic elemental emitters (a cf4 step: 11.3-12.1 s of compile CPU time with them, 6.0-6.7 s
# without); subprocesses inherit the flags
FAST_COMPILE = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
                "--xla_cpu_use_fusion_emitters=false")
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + FAST_COMPILE).strip()

import jax  # noqa: E402
import pytest  # noqa: E402

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # the first process of the session makes and removes it
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxvm-tests-jit-")
    atexit.register(functools.partial(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True))
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(16 << 30))
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_compilation_cache_max_size", int(os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"]))
jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True, scope="module")
def release_compiled_programs():
    """Drop the compiled programs of a test module when it ends: a worker runs many modules, and
    their executables (recompiled from the persistent cache where needed) would pile up to
    several GB per worker."""
    yield
    jax.clear_caches()
    gc.collect()


@pytest.fixture
def unoptimized_xla():
    """XLA without most optimisations, for a test whose time is compiles of tiny computations."""
    previous = jax.config.read("jax_disable_most_optimizations")
    jax.config.update("jax_disable_most_optimizations", True)
    yield
    jax.config.update("jax_disable_most_optimizations", previous)
