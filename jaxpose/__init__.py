"""jaxpose: differentiable multi-view pose fitting of small articulated animals in JAX.

Calibration and triangulation need double precision, so importing jaxpose turns on JAX's
64-bit mode (``jax_enable_x64``).
"""

import jax

jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
