"""jaxpose: differentiable multi-view pose fitting of small articulated animals in JAX.

Calibration and triangulation need double precision, so importing jaxpose turns on JAX's
64-bit mode (``jax_enable_x64``). JAX itself is not imported here (``jaxpose --help`` and
``jaxpose check`` start faster without it): where it is not imported yet, the mode is set
through ``JAX_ENABLE_X64``, which JAX reads when it is imported.
"""

import os
import sys

if "jax" in sys.modules:
    sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    os.environ["JAX_ENABLE_X64"] = "1"

__version__ = "0.1.0"
