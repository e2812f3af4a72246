"""The committed ShipArm PPO result through the new code path: residual policies are the env
``ShipArmResidual`` (envs.residual) configured by env kwargs, no longer PPOConfig fields.

``legacy_config`` maps a config saved by the old trainer (with ``residual``, ``residual_scale``,
``residual_fade``) to today's; the test checks that it builds the same wrapper around the same
ShipArm object as the old ``training.residual.wrap(make_functional("ShipArm", ...), ...)`` did, and
that the first two PPO iterations at a small scale give the numbers the old trainer gave
(``OLD_METRICS``, recorded with training/ppo.py before the split, float64 enabled, XLA level 0).
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np

import envs
from envs.residual import ResidualEnv
from training import ppo

ROOT = Path(__file__).resolve().parents[1]
JIT_OPTIONS = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}
RESIDUAL_FIELDS = ("residual", "residual_scale", "residual_fade")


def legacy_config(old: dict) -> ppo.PPOConfig:
    """Today's PPOConfig for a config of the old trainer: a residual moves into the env's kwargs."""
    old = dict(old)
    kind, scale, fade = (old.pop(k, d) for k, d in zip(RESIDUAL_FIELDS, ("none", [0.5], 1.0), strict=True))
    if kind != "none":
        kwargs = dict(json.loads(old["env_kwargs"]), residual=kind, residual_scale=list(scale), residual_fade=fade)
        old.update(env="ShipArmResidual", env_kwargs=json.dumps(kwargs))
    return ppo.PPOConfig.from_json(old)


# the old trainer's config of the small run, and its metrics for two iterations
OLD_SMALL = dict(env="ShipArm", env_kwargs='{"w_shaping": 0.0, "substeps": 1, "episode_time": 1.0, "window": 0.5}',
                 residual="rate", residual_scale=[0.2, 1.0, 1.0, 2.0], residual_fade=1.0, init_log_std=-1.0,
                 learning_rate=1e-3, num_envs=4, num_steps=5, num_minibatches=5, total_steps=40, hidden=[16, 16],
                 seed=0)
OLD_METRICS = {
    "approx_kl": [0.01309617019838144, 0.0022612632272403566],
    "clip_frac": [0.22500000894069672, 0.02500000037252903],
    "entropy": [1.6690955249727037, 1.6584739430531226],
    "episode_length": [2.5, 2.2857143878936768],
    "episode_return": [-11.7814359664917, -11.361981391906738],
    "episodes": [8.0, 7.0],
    "policy_loss": [-0.044739831532243965, -0.03053165502110935],
    "step_reward": [-4.712574005126953, -4.103989124298096],
    "value": [-0.5830014944076538, -0.1772976815700531],
    "value_loss": [61.577430725097656, 45.88630294799805],
}
OLD_FIRST_PARAM_SUM = 0.03104304149746895  # sum of the first parameter leaf after the two iterations


def test_committed_ship_config_builds_the_old_residual_env():
    """The committed run's saved config (ppo_ship_h100_summary.json) maps to ShipArmResidual with the
    same kind, scale and fade around the same ShipArm object; every other field is unchanged."""
    with open(ROOT / "benchmarks/results/ppo_ship_h100_summary.json") as f:
        old = json.load(f)["config"]
    assert (old["residual"], old["residual_scale"], old["residual_fade"]) == ("rate", [0.2, 1.0, 1.0, 2.0], 1.0)
    config = legacy_config(old)
    env = ppo.config_env(config)
    assert type(env) is envs.task_class("ShipArmResidual") and isinstance(env, ResidualEnv)
    assert (env.kind, env.fade) == ("rate", 1.0) and np.all(env.scale == [0.2, 1.0, 1.0, 2.0])
    assert env.env is envs.make_functional("ShipArm", **json.loads(old["env_kwargs"]))
    rest = {k: v for k, v in config.to_json().items() if k not in ("env", "env_kwargs")}
    assert rest == {k: v for k, v in old.items() if k not in ("env", "env_kwargs") + RESIDUAL_FIELDS}
    # the registered id's defaults are the committed set-up
    defaults = envs.make_functional("ShipArmResidual", **json.loads(old["env_kwargs"]))
    assert (defaults.kind, defaults.fade, list(defaults.scale)) == ("rate", 1.0, [0.2, 1.0, 1.0, 2.0])
    assert defaults.env is env.env


def test_first_iterations_match_the_old_trainer():
    """Two PPO iterations of the old small config through the new path give the old numbers."""
    config = legacy_config(OLD_SMALL)
    assert config.env == "ShipArmResidual"
    env = ppo.config_env(config)
    runner = ppo.init_runner(config, env, JIT_OPTIONS)
    runner, metrics = jax.jit(ppo.make_chunk(config, env, 2), compiler_options=JIT_OPTIONS)(runner)
    metrics = jax.device_get(metrics)
    for k, ref in OLD_METRICS.items():
        np.testing.assert_allclose(np.asarray(metrics[k], np.float64), ref, rtol=1e-5, atol=1e-7, err_msg=k)
    # a fingerprint of the parameters after the last update: a sum of 16 float32 biases that partly
    # cancel (0.031 of an absolute sum of 0.052); with this session's dependency versions the same code
    # as before gives it to 1.24e-5 relative (3.8e-7 absolute), so it is checked to 1e-4
    np.testing.assert_allclose(float(np.sum(jax.tree_util.tree_leaves(runner.params)[0])), OLD_FIRST_PARAM_SUM,
                               rtol=1e-4)
