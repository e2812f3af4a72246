"""Motion planning that leverages the inertial forces of a forced base (thesis sections 3.4-3.5, 4.5-4.6),
and the paths and optimiser that ``training.trajopt`` shares.

Not imported by ``import jaxvm`` (it needs optax): ``from jaxvm import planning``.

The arm moves from ``q0`` to ``q1`` inside a fixed window ``(T0, T1)`` under a base motion, and
the plan minimises the squared required torque (eqs. 3.22-3.25, 4.17) integrated over the *whole*
window (the joints also pay for holding still against the inertial forces)::

    P = int_{T0}^{T1} tau^T D tau + kappa ||D^1/2 Sigma_tau D^1/2||_F dt

with ``tau`` from :func:`jaxvm.forced.required_torque` (perfect tracking, section 3.4).

* :mod:`~jaxvm.planning.paths`: one shape basis (:func:`shape_basis`), one windowed joint path
  (:class:`WindowedPath`: the seed's profiles of eqs. 3.26-3.27, :func:`seed_path`, or minimum
  jerk, plus shape terms) and one window parametrisation (:func:`windows_from_params`).
* :mod:`~jaxvm.planning.optimise`: one multi-start optimiser (:func:`minimise`, :func:`make_step`).
* :mod:`~jaxvm.planning.base`: the base motion on the planning grid, known, assumed static, or
  predicted (AR, :mod:`jaxvm.prediction`) with the error std of eq. (4.26).
* :mod:`~jaxvm.planning.cost`: eqs. (4.17) and (4.25) on the grid.
* :mod:`~jaxvm.planning.planners`: Algs. 1-4 of Table 4.1 (:func:`optimise_windows`,
  :func:`receding_horizon`, section 4.6.5) and the full-shape planner (:func:`optimise_shape`).

All times are on a uniform planning grid (the base motion's sample times); integrals are
trapezoidal. Eq. (3.26) has a jerk jump at each window edge, so the discretised cost is smooth in
the windows except for kinks where an edge crosses a grid time. Everything is a pure function of
pytrees: jit, vmap and grad apply.
"""

from jaxvm.planning.base import (
    N_STD,
    Prediction,
    eta_motion,
    predict_base,
    prediction_error_std,
    sample_ship,
    static_base,
)
from jaxvm.planning.cost import (
    evaluate,
    perturbed_torque,
    torque_jacobian,
    torque_series,
    trajectory_cost,
    trapezoid_weights,
    window_cost,
)
from jaxvm.planning.optimise import METHODS, Descent, Optimizer, make_step, minimise, start
from jaxvm.planning.paths import (
    PROFILES,
    WindowedPath,
    initial_window_params,
    params_from_windows,
    seed_path,
    shape_basis,
    sinusoid_profile,
    windows_from_params,
)
from jaxvm.planning.planners import ALGORITHMS, optimise_shape, optimise_windows, receding_horizon

__all__ = [
    "ALGORITHMS", "METHODS", "N_STD", "PROFILES", "Descent", "Optimizer", "Prediction", "WindowedPath",
    "eta_motion", "evaluate", "initial_window_params", "make_step", "minimise", "optimise_shape",
    "optimise_windows", "params_from_windows", "perturbed_torque", "predict_base", "prediction_error_std",
    "receding_horizon", "sample_ship", "seed_path", "shape_basis", "sinusoid_profile", "start", "static_base",
    "torque_jacobian", "torque_series", "trajectory_cost", "trapezoid_weights", "window_cost",
    "windows_from_params",
]
