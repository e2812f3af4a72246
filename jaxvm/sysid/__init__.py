"""Differentiable system identification of vehicle-manipulator systems (issue 20, point 5).

* :mod:`jaxvm.sysid.inertial`: the linear-in-parameters regressor ``Y(Q, v, vdot) pi = tau`` of
  the rigid-body dynamics (eq. 2.14), base parameters and least squares (method b), and the
  physical parametrisations (log-Cholesky pseudo-inertia, positive-definite matrices);
* :mod:`jaxvm.sysid.shooting`: gradient descent through batched ``jaxvm.rollout`` on multiple
  shooting windows with optax, for hydrodynamic and inertial parameters (method a);
* :mod:`jaxvm.sysid.record`: recorded trajectories, their checks and files, measurement noise,
  filters, and the two simulators that make validation data (MuJoCo C, jaxvm);
* :mod:`jaxvm.sysid.fitted`: fitted parameters as a JSON file that loads back into a preset.

Not imported by ``import jaxvm`` (it needs optax): ``from jaxvm import sysid``. The command line
is ``python -m jaxvm.sysid`` (:mod:`jaxvm.sysid.__main__`).
"""

from jaxvm.sysid import design, fitted, inertial, record, shooting

__all__ = ["design", "fitted", "inertial", "record", "shooting"]
