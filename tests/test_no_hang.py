"""No hang at any size (issue 21.1): batched CPU rollouts above linalg.UNROLL_MAX.

A 19-joint chain on a free base (nv = 25) under ``jit(vmap(rollout))`` at batch 1024 used to
compile and then never return on a 2-core CPU (every Eigen worker waiting in LAPACK's batched
potrf). Each size runs in a subprocess with a deadline, so that a hang fails the test instead of
hanging CI.
"""

import os
import subprocess
import sys
import textwrap

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEADLINE_S = 900  # compile (about 20 s on an idle 2-core CPU) and 5 steps, with room for a loaded CI host

SCRIPT = textwrap.dedent("""
    import sys

    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxvm


    def rollout(model, state, taus, dt):
        return jaxvm.rollout(jaxvm.System.make(model, integrator="rkmk4"), state, taus, dt)


    nv, batch = int(sys.argv[1]), int(sys.argv[2])
    links = [jaxvm.Link(name=f"l{k}", parent=None if k == 0 else f"l{k - 1}", joint="revolute",
                        axis=(0.0, 1.0, 0.0) if k % 2 else (0.0, 0.0, 1.0), pos=(0.0, 0.0, 0.1), mass=1.0,
                        inertia=np.diag([0.01, 0.02, 0.03]), com=(0.01, 0.0, 0.05)) for k in range(nv - 6)]
    model = jaxvm.build_model("SE3", links, base_body=jaxvm.BaseBody("vehicle", 10.0, np.eye(3)))
    rng = np.random.default_rng(0)
    one = jaxvm.State.make(model)
    states = jaxvm.State(R=jnp.broadcast_to(one.R, (batch, 3, 3)), p=jnp.zeros((batch, 3)),
                         q=jnp.asarray(rng.normal(size=(batch, model.n)), one.q.dtype),
                         v=jnp.asarray(0.1 * rng.normal(size=(batch, model.nv)), one.v.dtype))
    taus = jnp.zeros((5, model.nv), one.v.dtype)
    final = jax.jit(jax.vmap(lambda s: rollout(model, s, taus, 1e-3)[0]))(states)
    assert final.v.shape == (batch, nv) and bool(jnp.all(jnp.isfinite(final.v))), "non-finite rollout"
    print("ok", nv)
""")


@pytest.mark.parametrize("nv", [25, 32, 48])
def test_batched_cpu_rollout_above_unroll_max_returns(nv):
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    try:
        out = subprocess.run([sys.executable, "-c", SCRIPT, str(nv), "1024"], cwd=ROOT, env=env, capture_output=True,
                             text=True, timeout=DEADLINE_S)
    except subprocess.TimeoutExpired as e:
        pytest.fail(f"nv = {nv}: the batched rollout did not return within {DEADLINE_S} s (a hang)\n{e.stderr}")
    assert out.returncode == 0, out.stderr[-4000:]
    assert out.stdout.strip().endswith(f"ok {nv}")
