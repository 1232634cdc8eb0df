"""Test-suite configuration: float64 by default (tests choose it explicitly; the library never does),
and float32 tests cast their inputs."""

import jax

jax.config.update("jax_enable_x64", True)
