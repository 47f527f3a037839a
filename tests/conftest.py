"""Test configuration: the physics runs in float64, switched on here at the entry point."""

import jax

jax.config.update("jax_enable_x64", True)
