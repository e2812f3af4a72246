"""Validation tests run in float64 (DESIGN.md conventions)."""

import jax

jax.config.update("jax_enable_x64", True)
