"""One least-squares solver family for calibration, per-frame fitting and sequence solves.

- :mod:`~jaxpose.solvers.status`: one status vocabulary (``optimistix.RESULTS``'s order) and one
  result type, :class:`SolveResult`.
- :mod:`~jaxpose.solvers.robust`: one robust-loss Module family (linear, Huber, soft-L1, Cauchy)
  used both as IRLS weights and as a residual reweighting, and the one ``safe_norm``.
- :mod:`~jaxpose.solvers.dense`: dense damped Gauss–Newton and optimistix's Levenberg–Marquardt
  (the reference path), for small problems under ``vmap``.
- :mod:`~jaxpose.solvers.schur`: Levenberg–Marquardt on block-structured problems whose local
  blocks (board poses, frame poses) are eliminated by a Schur complement.
- :mod:`~jaxpose.solvers.covariance`: the Gauss–Newton covariance at a solution, dense or with
  the local blocks eliminated.
"""

from jaxpose.solvers.covariance import (
    Covariance,
    consider_covariance,
    gauss_newton_covariance,
    inherited_covariance,
    structured_covariance,
)
from jaxpose.solvers.dense import AbstractDenseSolver, GaussNewton, OptimistixLM
from jaxpose.solvers.robust import (
    AbstractRobustLoss,
    Cauchy,
    Huber,
    Linear,
    SoftL1,
    robust_loss,
    safe_norm,
)
from jaxpose.solvers.schur import StructuredLM, StructuredProblem
from jaxpose.solvers.status import (
    DIVERGED,
    MAX_STEPS,
    NONFINITE,
    STATUS_NAMES,
    SUCCESSFUL,
    SolveResult,
    status_code,
)

__all__ = [
    "DIVERGED",
    "MAX_STEPS",
    "NONFINITE",
    "STATUS_NAMES",
    "SUCCESSFUL",
    "AbstractDenseSolver",
    "AbstractRobustLoss",
    "Cauchy",
    "Covariance",
    "consider_covariance",
    "GaussNewton",
    "Huber",
    "Linear",
    "OptimistixLM",
    "SoftL1",
    "SolveResult",
    "StructuredLM",
    "StructuredProblem",
    "gauss_newton_covariance",
    "inherited_covariance",
    "robust_loss",
    "safe_norm",
    "status_code",
    "structured_covariance",
]
