"""Write tests/data/step_reference.npz: the outputs of the stepping functions that existed before
``jaxvm.System`` (``jaxvm.step(model, ...)``, ``hydro.step``, ``forced.rollout``, ``space.reduced_step``)
on fixed inputs, in float64. Run from the repository root at the commit that adds this file
(``PYTHONPATH=. python tests/data/make_step_reference.py``); tests/test_system.py checks ``jaxvm.step`` on a
``jaxvm.System`` against it."""

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxvm  # noqa: E402
from jaxvm import dem, forced, hydro, space  # noqa: E402
from jaxvm.presets import marine  # noqa: E402
from tests.helpers import random_model, random_state  # noqa: E402
from tests.test_space import initial_state, random_space_manipulator  # noqa: E402

STEPS, DT = 10, 0.01
out = {}


def put(prefix, s):
    for k in ("R", "p", "q", "v"):
        out[f"{prefix}/{k}"] = np.asarray(getattr(s, k))


def put_inputs(prefix, s, tau, f_ext=None):
    put(prefix + "/in", s)
    out[prefix + "/tau"] = np.asarray(tau)
    if f_ext is not None:
        out[prefix + "/f_ext"] = np.asarray(f_ext)


def run(step, s):
    step = jax.jit(step)
    for _ in range(STEPS):
        s = step(s)
    return s


# rigid: a random SE3 tree, every integrator, without and with external wrenches
rng = np.random.default_rng(0)
model = random_model(rng)
s0 = random_state(rng, model, speed=0.5)
tau = jnp.asarray(rng.normal(size=model.nv))
f_ext = jnp.asarray(rng.normal(size=(model.n + 1, 6)))
put_inputs("rigid", s0, tau, f_ext)
for name in jaxvm.INTEGRATORS:
    put(f"rigid/{name}", run(lambda s, name=name: jaxvm.step(model, s, tau, DT, name), s0))
    put(f"rigid_fext/{name}", run(lambda s, name=name: jaxvm.step(model, s, tau, DT, name, f_ext), s0))

# marine: BlueROV2 + Alpha 5 with a current and its rate, every integrator, and with f_ext
model, h = marine.bluerov2_alpha5(jnp.float64)
rng = np.random.default_rng(1)
s0 = random_state(rng, model, speed=0.3)
tau = jnp.asarray(rng.normal(size=model.nv))
f_ext = jnp.asarray(rng.normal(size=(model.n + 1, 6)))
current, rate = jnp.asarray([0.3, -0.2, 0.1]), jnp.asarray([0.05, 0.02, -0.01])
put_inputs("marine", s0, tau, f_ext)
out["marine/current"], out["marine/current_rate"] = np.asarray(current), np.asarray(rate)
for name in jaxvm.INTEGRATORS:
    put(f"marine/{name}", run(lambda s, name=name: hydro.step(model, h, s, tau, DT, name, current, rate), s0))
    put(f"marine_fext/{name}",
        run(lambda s, name=name: hydro.step(model, h, s, tau, DT, name, current, rate, f_ext), s0))

# forced base: a random SE3 arm on a rolling base (eq. 3.28), constant joint torques
rng = np.random.default_rng(2)
model = random_model(rng)
q0, qd0 = jnp.asarray(rng.normal(size=model.n)), jnp.asarray(0.5 * rng.normal(size=model.n))
tau_q = jnp.asarray(rng.normal(size=model.n))
roll = forced.roll_motion(0.2, 1.3, 0.1)
t0 = 0.3
times, qs, qds = forced.rollout(model, roll, q0, qd0, lambda t, q, qd: tau_q, t0, DT, STEPS)
out["forced/q0"], out["forced/qd0"], out["forced/tau"], out["forced/t0"] = map(np.asarray, (q0, qd0, tau_q, t0))
out["forced/t"], out["forced/q"], out["forced/qd"] = np.asarray(times[-1]), np.asarray(qs[-1]), np.asarray(qds[-1])

# reduced free-floating dynamics (space.reduced_step) and the DEM (a rigid SO3 system)
rng = np.random.default_rng(3)
model = random_space_manipulator(rng, 4)
s0 = initial_state(rng, model, angular_momentum=1.5)
tau_q = jnp.asarray(rng.normal(size=model.n))
put_inputs("reduced", s0, tau_q)
put("reduced/rkmk4", run(lambda s: space.reduced_step(model, s, tau_q, DT), s0))
dem_model = dem.from_space_manipulator(model, "ee")
rng = np.random.default_rng(4)
s0 = initial_state(rng, model, angular_momentum=0.0)
ds0 = dem.to_dem_state(model, s0)
tau = jnp.concatenate([jnp.zeros(3), jnp.asarray(rng.normal(size=model.n))])
put_inputs("dem", ds0, tau)
for name in jaxvm.INTEGRATORS:
    put(f"dem/{name}", run(lambda s, name=name: jaxvm.step(dem_model, s, tau, DT, name), ds0))

np.savez("tests/data/step_reference.npz", **out)
print(len(out), "arrays")
