"""A system: the model plus what acts on it, and the options of its step (DESIGN.md data flow).

``System.make(model, ...)`` builds one; :func:`jaxvm.step` and :func:`jaxvm.rollout` step every
kind of system the same way (:mod:`jaxvm.integrate`):

* rigid: ``dynamics.forward_dynamics`` (eqs. 2.11-2.26), with external body wrenches ``f_ext``;
* marine: ``hydro`` (a :class:`jaxvm.hydro.Hydro`) with an optional inertial-frame ``current``
  and ``current_rate`` (eq. 2.58, :func:`jaxvm.hydro.forward_dynamics`);
* forced base: a prescribed ``base_motion`` ``t -> (R, p, V, Vdot)`` that the arm does not
  influence (eq. 3.16, :mod:`jaxvm.forced`), with the rigid or the marine force model. The state
  is a :class:`jaxvm.State` whose ``t`` holds the time: the base pose and twist of every stage
  and of the result are the prescribed ones at the stage's time, only the joints are
  integrated, and the generalised forces are the joint torques (n,);
* ball joints in the arm (:mod:`jaxvm.model`): the rigid system, with ``f_ext``; hydro, a
  forced base and the reduced dynamics are for 1-DoF arms, and the dynamics are dense;
* reduced: the free-floating momentum-reduced dynamics (eqs. 2.79, 2.85-2.88,
  :func:`jaxvm.space.reduced_forward_dynamics`): the base twist of every stage and of the
  result follows from the spatial momentum, which is conserved (it is taken from the state at
  the start of each step); the generalised forces are the joint torques (n,).

Options are static (part of the pytree's treedef, so a jit cache key): ``integrator`` (one of
:data:`INTEGRATORS`), ``impl`` (the dynamics' implementation, ``"auto"``, ``"dense"`` or
``"unrolled"``, or ``"batched"`` for batches of states, :data:`IMPLS`), ``stages`` (``"auto"``,
``"scan"`` or ``"inline"``: whether the RK4-tableau integrators
trace their stages once in a ``lax.scan`` or four times; the same numbers either way,
:func:`jaxvm.integrate.resolve_stages`) and ``orthonormalize``: with it on (the default) every step ends with one
Newton step of the polar projection of R onto SO(3) (:func:`jaxvm.lie.reorthonormalize`),
which removes the rounding drift of long float32 rollouts (``|R^T R - I|`` stays at rounding
level) and changes no digit that matters in float64: the exponential updates leave R on the
group up to rounding, so the projection is a correction of rounding size and the schemes keep
their order.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxvm import checks, dynamics, forced, space
from jaxvm import hydro as hydro_lib
from jaxvm.model import Model, State

INTEGRATORS = ("euler", "rk4", "rkmk4", "cf4", "rk4_euler_zyx", "rk4_quaternion")
"""The integrators of :mod:`jaxvm.integrate` (``"rk4"`` is an alias of ``"rkmk4"``)."""

IMPLS = ("auto", "dense", "unrolled", "batched")
"""Values of the ``impl`` option: the dynamics' implementations of :data:`jaxvm.linalg.IMPLS`, and
``"batched"``: a batch of states stepped at once on the batch-innermost implementation
(:func:`jaxvm.integrate.uses_batched`; rigid systems with 1-DoF joints, RKMK4)."""

STAGES = ("auto", "scan", "inline")
"""Values of the ``stages`` option: how the RK4-tableau integrators trace their stages
(:func:`jaxvm.integrate.resolve_stages`)."""

_DATA = ("model", "hydro", "current", "current_rate", "f_ext")


@jax.tree_util.register_pytree_node_class
@dataclasses.dataclass(frozen=True)
class System:
    """A model and what acts on it (see the module docstring); build it with :meth:`make`.

    ``base_motion`` is a pytree child when it holds arrays (e.g. a
    :class:`jaxvm.forced.SampledBaseMotion`) and static when it is a plain function.
    """

    model: Model
    hydro: hydro_lib.Hydro | None = None
    current: jax.Array | None = None
    current_rate: jax.Array | None = None
    base_motion: Callable | None = None
    f_ext: jax.Array | None = None
    reduced: bool = False
    integrator: str = "rkmk4"
    impl: str = "auto"
    orthonormalize: bool = True
    stages: str = "auto"

    def tree_flatten(self):
        motion_is_data = self.base_motion is not None and not _plain_function(self.base_motion)
        children = tuple(getattr(self, k) for k in _DATA) + ((self.base_motion if motion_is_data else None),)
        aux = (None if motion_is_data else self.base_motion, motion_is_data, self.reduced, self.integrator,
               self.impl, self.orthonormalize, self.stages)
        return children, aux

    @classmethod
    def tree_unflatten(cls, aux, children):
        static_motion, motion_is_data, reduced, integrator, impl, ortho, stages = aux
        fields = dict(zip(_DATA, children[:-1], strict=True))
        motion = children[-1] if motion_is_data else static_motion
        return cls(**fields, base_motion=motion, reduced=reduced, integrator=integrator, impl=impl,
                   orthonormalize=ortho, stages=stages)

    @staticmethod
    def make(model: Model, hydro=None, current=None, current_rate=None, base_motion=None, f_ext=None,
             reduced: bool = False, integrator: str = "rkmk4", impl: str = "auto",
             orthonormalize: bool = True, stages: str = "auto") -> System:
        """Validate every argument (errors name it) and build the system."""
        where = "jaxvm.System.make"
        if not isinstance(model, Model):
            raise TypeError(f"{where}: model must be a jaxvm.Model, got {type(model).__name__}")
        dtype = model.inertia.dtype
        if hydro is not None:
            if not isinstance(hydro, hydro_lib.Hydro):
                raise TypeError(f"{where}: hydro must be a jaxvm.hydro.Hydro (jaxvm.hydro.build), "
                                f"got {type(hydro).__name__}")
            checks.shape("hydro.added_mass", hydro.added_mass, (model.n + 1, 6, 6), where)
        if current is not None:
            if hydro is None:
                raise ValueError(f"{where}: current is given but hydro is None (a current acts through the "
                                 f"hydrodynamics)")
            current = jnp.asarray(current, dtype)
            checks.shape("current", current, (3,), where)
        if current_rate is not None:
            if current is None:
                raise ValueError(f"{where}: current_rate is given but current is None")
            current_rate = jnp.asarray(current_rate, dtype)
            checks.shape("current_rate", current_rate, (3,), where)
        if f_ext is not None:
            f_ext = jnp.asarray(f_ext, dtype)
            checks.shape("f_ext", f_ext, (model.n + 1, 6), where)
        if not isinstance(reduced, bool):
            raise TypeError(f"{where}: reduced must be a bool, got {reduced!r}")
        if base_motion is not None:
            if not callable(base_motion):
                raise TypeError(f"{where}: base_motion must be a callable t -> (R, p, V, Vdot) (see jaxvm.forced), "
                                f"got {type(base_motion).__name__}")
            if reduced:
                raise ValueError(f"{where}: base_motion and reduced=True exclude each other (a prescribed base "
                                 f"does not follow from the momentum)")
            forced.check_model(model)
        if reduced:
            if hydro is not None:
                raise ValueError(f"{where}: reduced=True is the free-floating rigid system; it takes no hydro")
            space.check_floating(model)
        if integrator not in INTEGRATORS:
            raise ValueError(f"{where}: integrator must be one of {INTEGRATORS}, got {integrator!r}")
        if impl not in IMPLS:
            raise ValueError(f"{where}: impl must be one of {IMPLS}, got {impl!r}")
        if not isinstance(stages, str) or stages not in STAGES:
            raise ValueError(f"{where}: stages must be one of {STAGES}, got {stages!r}")
        if not isinstance(orthonormalize, bool):
            raise TypeError(f"{where}: orthonormalize must be a bool, got {orthonormalize!r}")
        if impl == "batched":
            bad = [k for k, x in (("hydro", hydro), ("base_motion", base_motion)) if x is not None]
            bad += ["reduced=True"] if reduced else []
            bad += [f"integrator={integrator!r}"] if integrator not in ("rk4", "rkmk4") else []
            bad += ["ball joints"] if model.nb else []
            if bad:
                raise ValueError(f'{where}: impl="batched" steps rigid systems with 1-DoF joints by RKMK4; got '
                                 f'{", ".join(bad)} (use impl="auto", "dense" or "unrolled")')
        if model.nb:
            names = [model.body_names[k + 1] for k in model.ball_joints]
            unsupported = [k for k, x in (("hydro", hydro), ("base_motion", base_motion)) if x is not None]
            unsupported += ["reduced=True"] if reduced else []
            if unsupported:
                raise ValueError(f"{where}: {', '.join(unsupported)} with ball joints (bodies {names}) is not "
                                 f"supported; a model with ball joints steps as a rigid system (f_ext allowed)")
            if impl == "unrolled":
                raise ValueError(f'{where}: impl="unrolled" does not support ball joints (bodies {names}); use '
                                 f'impl="dense" or impl="auto"')
        return System(model=model, hydro=hydro, current=current, current_rate=current_rate,
                      base_motion=base_motion, f_ext=f_ext, reduced=reduced, integrator=integrator, impl=impl,
                      orthonormalize=orthonormalize, stages=stages)

    @property
    def nu(self) -> int:
        """Size of the generalised forces a step takes: the joints (n) for a forced base or the
        reduced dynamics, the whole velocity (m + n) otherwise."""
        return self.model.n if self.base_motion is not None or self.reduced else self.model.nv

    def momentum(self, state: State):
        """The quantity a step conserves by construction: the inertial spatial momentum h_0 for
        the reduced dynamics (eq. 2.79), None for every other system."""
        return dynamics.spatial_momentum(self.model, state) if self.reduced else None

    def constrain(self, state: State, momentum=None) -> State:
        """The state the dynamics see: the prescribed base pose and twist at ``state.t`` for a
        forced base, the base twist of the momentum ``momentum`` (eq. 2.79) for the reduced
        dynamics, the state itself otherwise."""
        if self.base_motion is not None:
            R, p, V, _ = forced.evaluate(self.base_motion, state.t)
            return State(R=R, p=p, q=state.q, v=jnp.concatenate([V, state.v[6:]]), t=state.t)
        if self.reduced:
            s = space.free_floating_state(self.model, state.R, state.p, state.q, state.v[self.model.m:], momentum,
                                          **self._impl_kwargs())
            return dataclasses.replace(s, t=state.t)
        return state

    def acceleration(self, state: State, tau):
        """``vdot`` of the system at a (constrained, :meth:`constrain`) state under ``tau``
        (:attr:`nu`,), held constant over a step."""
        model, kw = self.model, self._impl_kwargs()
        if self.base_motion is not None:
            _, _, _, Vdot = forced.evaluate(self.base_motion, state.t)
            qdd = forced.forward_dynamics(model, self.base_motion, state.t, state.q, state.v[6:], tau,
                                          hydro=self.hydro, current=self.current, current_rate=self.current_rate,
                                          f_ext=self.f_ext, **kw)
            return jnp.concatenate([Vdot, qdd])
        if self.reduced:
            return jnp.concatenate(space.reduced_forward_dynamics(model, state, tau, self.f_ext, **kw))
        if self.hydro is not None:
            return hydro_lib.forward_dynamics(model, self.hydro, state, tau, self.current, self.current_rate,
                                          self.f_ext, **kw)
        return dynamics.forward_dynamics(model, state, tau, self.f_ext, **kw)

    def _impl_kwargs(self) -> dict:
        # the one place where the option ``impl`` reaches the dynamics (of one state: "batched"
        # serves batches in jaxvm.step and jaxvm.rollout only)
        return dict(impl="auto" if self.impl == "batched" else self.impl)


def _plain_function(x) -> bool:
    """Whether ``x`` is a function with no arrays of its own (a single pytree leaf)."""
    leaves = jax.tree_util.tree_leaves(x)
    return len(leaves) == 1 and leaves[0] is x
