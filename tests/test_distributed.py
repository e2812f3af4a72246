"""Data-parallel PPO (training/distributed.py) on 4 CPU devices against 1 device, same seeds.

XLA_FLAGS=--xla_force_host_platform_device_count=4 must be set before jax is imported, so the
comparison runs in a fresh interpreter (a subprocess) that prints its measurements as JSON.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import json, tempfile
import jax, jax.numpy as jnp, numpy as np
from tests.test_ppo import PointMass
from training import distributed, ppo

assert jax.device_count() == 4, jax.devices()
env = PointMass()
config = ppo.PPOConfig(env="PointMass", total_steps=4 * 16 * 16, num_envs=16, num_steps=16, num_minibatches=2,
                       update_epochs=2, learning_rate=3e-3, hidden=(16, 16), seed=3, iterations_per_call=4)
runner0 = ppo.init_runner(config, env)
out = {}
results = {}
out_dir = tempfile.mkdtemp()
for n in (1, 4):
    mesh = distributed.make_mesh(n)
    if n == 1:
        chunk = distributed.make_sharded_chunk(config, env, mesh, 4, runner0)
        runner, metrics = chunk(distributed.place(runner0, mesh))
    else:  # the full training loop: placement, sharded chunk, CSV, checkpoint of the sharded state
        runner, history = distributed.train(config, env, mesh, out=out_dir, progress=False, log=lambda *_: None)
        metrics = {k: np.array([h[k] for h in history]) for k in history[0] if k in results[1][1]}
    leaf = jax.tree_util.tree_leaves(runner.params)[0]
    out[f"param_shardings_{n}"] = str(leaf.sharding.spec)
    out[f"env_obs_spec_{n}"] = str(runner.env_state.env.obs.sharding.spec)
    # the replicated parameters must be the same on every device
    out[f"replica_spread_{n}"] = max(
        float(np.max(np.abs(np.asarray(s.data) - np.asarray(x.addressable_shards[0].data))))
        for x in jax.tree_util.tree_leaves(runner.params) for s in x.addressable_shards)
    results[n] = (jax.device_get(runner), jax.device_get(metrics))

def max_diff(a, b):
    return max(float(np.max(np.abs(np.asarray(x, np.float64) - np.asarray(y, np.float64))))
               for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True))

(r1, m1), (r4, m4) = results[1], results[4]
out["params_diff"] = max_diff(r1.params, r4.params)
out["params_change"] = max_diff(r1.params, runner0.params)
out["obs_stats_diff"] = max_diff(r1.obs_stats, r4.obs_stats)
out["env_obs_diff"] = max_diff(r1.env_state.env.obs, r4.env_state.env.obs)
out["metrics_rel_diff"] = {k: float(np.max(np.abs(m1[k] - m4[k]) / np.maximum(1.0, np.abs(m1[k])))) for k in m1}
out["episodes"] = [float(x) for x in m4["episodes"]]
out["iteration"] = [int(r1.iteration), int(r4.iteration)]

# the rollout alone: envs sharded over 4 devices vs unsharded on one
mesh = distributed.make_mesh(4)
_, traj4 = distributed.make_sharded_rollout(config, env, mesh, runner0)(distributed.place(runner0, mesh))
_, traj = jax.jit(ppo.make_rollout(config, env))(runner0)
out["rollout_spec"] = str(traj4.obs.sharding.spec)
out["rollout_diff"] = max_diff(traj, traj4)
out["rollout_reward_scale"] = float(np.max(np.abs(np.asarray(traj.reward))))
# the checkpoint written by the 4-device run gives the 1-device run's actions
policy = ppo.load_policy(out_dir)
direct = ppo.make_policy(config, 1, r1.params, r1.obs_stats)
obs = jax.random.normal(jax.random.PRNGKey(0), (64, 2))
out["checkpoint_action_diff"] = float(np.max(np.abs(np.asarray(policy(obs)) - np.asarray(direct(obs)))))
bad = ppo.PPOConfig(**{**config.__dict__, "num_envs": 18})
try:
    distributed.make_sharded_chunk(bad, env, mesh, 1, runner0)
except ValueError as e:
    out["divisibility_error"] = str(e)
print("RESULT " + json.dumps(out))
"""


def test_four_devices_match_one():
    env = dict(os.environ)
    env["XLA_FLAGS"] = ("--xla_force_host_platform_device_count=4 --xla_backend_optimization_level=0 "
                        "--xla_llvm_disable_expensive_passes=true")  # compile faster; speed is not tested here
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=900)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert proc.returncode == 0 and lines, proc.stderr[-4000:]
    r = json.loads(lines[-1][len("RESULT "):])
    print(json.dumps(r, indent=1))
    assert r["iteration"] == [4, 4]
    assert r["episodes"] == [0.0, 0.0, 0.0, 16.0]  # 50-step episodes of all 16 envs end in iteration 4
    assert r["env_obs_spec_4"] == "P('data',)" and r["param_shardings_4"] == "P()"
    assert r["replica_spread_4"] == 0.0  # pmean-ed gradients keep the replicas identical
    assert r["params_change"] > 1e-3  # training moved the parameters ...
    assert r["params_diff"] < 1e-5  # ... identically on 4 devices and on 1 (float32 round-off)
    assert r["obs_stats_diff"] < 1e-5
    assert r["env_obs_diff"] < 1e-5
    assert all(v < 1e-5 for v in r["metrics_rel_diff"].values()), r["metrics_rel_diff"]
    assert r["checkpoint_action_diff"] < 1e-5
    assert "num_envs=18 must be divisible by the 4 devices" in r["divisibility_error"]
    assert r["rollout_spec"] == "P(None, 'data')"
    assert r["rollout_diff"] < 1e-6 * max(1.0, r["rollout_reward_scale"])


def test_mesh_errors_and_specs():
    import jax
    import pytest
    from jax.sharding import PartitionSpec as P

    from tests.test_ppo import initial
    from training import distributed

    with pytest.raises(ValueError, match="--devices"):
        distributed.make_mesh(jax.device_count() + 1)
    mesh = distributed.make_mesh(1)
    assert mesh.axis_names == ("data",) and mesh.size == 1
    specs = distributed.runner_specs(initial())
    assert specs.env_state == P("data") and specs.rng == P("data")
    assert specs.params == P() and specs.opt_state == P() and specs.obs_stats == P() and specs.iteration == P()
