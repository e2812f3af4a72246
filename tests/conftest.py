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
import os
import shutil
import tempfile

import jax

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:  # the first process of the session makes and removes it
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="jaxvm-tests-jit-")
    atexit.register(functools.partial(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True))
os.environ.setdefault("JAX_COMPILATION_CACHE_MAX_SIZE", str(16 << 30))
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_compilation_cache_max_size", int(os.environ["JAX_COMPILATION_CACHE_MAX_SIZE"]))
jax.config.update("jax_enable_x64", True)
