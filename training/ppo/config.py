"""``PPOConfig``: the hyper-parameters of one run, a frozen value that jit sees, and the env it names.

The env is ``envs.make_functional(config.env, **json.loads(config.env_kwargs))``: any task of the
one registry ``envs.TASKS`` with its constructor arguments. Task-specific training set-ups (e.g. a
residual policy on ShipArm's controller) are env ids or env kwargs, never fields of this config.
"""

from __future__ import annotations

import dataclasses
import json
import math
from numbers import Integral, Real

INT_FIELDS = ("total_steps", "num_envs", "num_steps", "num_minibatches", "update_epochs", "iterations_per_call")
BOOL_FIELDS = ("anneal_lr", "normalize_obs", "normalize_advantages")
# name -> (low, high, low inclusive, high inclusive); None: unbounded on that side
RANGES = {
    "learning_rate": (0.0, None, False, False),
    "gamma": (0.0, 1.0, False, True),
    "gae_lambda": (0.0, 1.0, True, True),
    "clip_eps": (0.0, None, False, False),
    "vf_clip": (0.0, None, False, False),
    "ent_coef": (0.0, None, True, False),
    "vf_coef": (0.0, None, True, False),
    "max_grad_norm": (0.0, None, False, False),
    "reward_scale": (0.0, None, False, False),
    "init_log_std": (None, None, False, False),
}


def range_text(low, high, low_closed, high_closed) -> str:
    """``(0, 1]``-style text of a range; ``finite`` when unbounded on both sides."""
    if low is None and high is None:
        return "finite"
    left = ("[" if low_closed else "(") + ("-inf" if low is None else f"{low:g}")
    right = ("inf" if high is None else f"{high:g}") + ("]" if high_closed else ")")
    return f"in {left}, {right}"


def in_range(v: float, low, high, low_closed, high_closed) -> bool:
    if not math.isfinite(v):
        return False
    if low is not None and not (v >= low if low_closed else v > low):
        return False
    return high is None or (v <= high if high_closed else v < high)


def parse_env_kwargs(text) -> dict:
    """The task's constructor arguments from their JSON text (a JSON object); ValueError otherwise."""
    try:
        value = json.loads(text)
    except (TypeError, json.JSONDecodeError) as e:
        raise ValueError(f"PPOConfig.env_kwargs must be a JSON object of the task's keyword arguments, e.g. "
                         f"'{{\"prediction\": \"oracle\"}}'; got {text!r} ({e})") from None
    if not isinstance(value, dict):
        raise ValueError(f"PPOConfig.env_kwargs must be a JSON object of the task's keyword arguments, got {text!r} "
                         f"(a JSON {type(value).__name__})")
    return value


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Hyper-parameters. One iteration collects ``num_envs * num_steps`` env steps. Every field is
    checked at construction: a ValueError names the field, its range and the value given."""

    env: str = "SpaceArm"  # a task of envs.TASKS (e.g. SpaceArm, ShipArm, AUVArm, ShipArmResidual)
    env_kwargs: str = "{}"  # JSON object of task constructor arguments, e.g. '{"prediction": "oracle"}'
    total_steps: int = 2_000_000
    num_envs: int = 256
    num_steps: int = 64  # rollout length per env and iteration
    num_minibatches: int = 8  # must divide num_steps (each minibatch takes num_steps/M steps of every env)
    update_epochs: int = 4
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    vf_clip: float = 10.0  # clip range of the value update (in units of the scaled return)
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    reward_scale: float = 1.0
    hidden: tuple[int, ...] = (64, 64)
    init_log_std: float = -0.5
    normalize_obs: bool = True
    normalize_advantages: bool = True
    seed: int = 0
    iterations_per_call: int = 1  # iterations fused into one jitted call between host-side logs

    def __post_init__(self):
        if not isinstance(self.env, str) or not self.env:
            raise ValueError(f"PPOConfig.env must be a task name (envs.TASKS), got {self.env!r}")
        if isinstance(self.env_kwargs, dict):  # a dict is accepted and kept as its JSON text
            object.__setattr__(self, "env_kwargs", json.dumps(self.env_kwargs, sort_keys=True))
        parse_env_kwargs(self.env_kwargs)
        for name in INT_FIELDS + ("seed",):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, Integral):
                raise ValueError(f"PPOConfig.{name} must be an integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in INT_FIELDS:
            if getattr(self, name) < 1:
                raise ValueError(f"PPOConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.num_steps % self.num_minibatches:
            raise ValueError(f"PPOConfig.num_minibatches must divide PPOConfig.num_steps, got "
                             f"{self.num_minibatches} and {self.num_steps}")
        for name in BOOL_FIELDS:
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"PPOConfig.{name} must be True or False, got {getattr(self, name)!r}")
        for name, bounds in RANGES.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, Real) or not in_range(float(v), *bounds):
                raise ValueError(f"PPOConfig.{name} must be {range_text(*bounds)}, got {v!r}")
            object.__setattr__(self, name, float(v))
        hidden = (self.hidden,) if isinstance(self.hidden, Integral) else tuple(self.hidden)
        if not hidden or any(isinstance(h, bool) or not isinstance(h, Integral) or h < 1 for h in hidden):
            raise ValueError(f"PPOConfig.hidden must be one or more layer widths >= 1, got {self.hidden!r}")
        object.__setattr__(self, "hidden", tuple(int(h) for h in hidden))

    @property
    def batch_size(self) -> int:
        return self.num_envs * self.num_steps

    @property
    def num_iterations(self) -> int:
        """``total_steps / batch_size``, rounded up to whole jitted calls (no recompile for a remainder)."""
        n, k = max(1, self.total_steps // self.batch_size), self.iterations_per_call
        return -(-n // k) * k

    def to_json(self) -> dict:
        """The fields as JSON values (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_json(cls, data: dict, where: str = "the saved config") -> PPOConfig:
        """The config of :meth:`to_json`; fields this version does not have are a ValueError naming them
        (e.g. ``residual``: residual policies are now the env ``ShipArmResidual``, ``envs.residual``)."""
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = {k: v for k, v in data.items() if k not in fields}
        if unknown:
            raise ValueError(f"{where} has PPOConfig fields this version does not know: {unknown}; residual "
                             f"policies are the env ShipArmResidual (envs.residual) with residual, residual_scale "
                             f"and residual_fade in env_kwargs")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def differences(saved: PPOConfig, given: PPOConfig) -> list[str]:
    """``"name: saved X, given Y"`` for every field where two configs differ (``env_kwargs`` by content)."""
    out = []
    for f in dataclasses.fields(PPOConfig):
        a, b = getattr(saved, f.name), getattr(given, f.name)
        if f.name == "env_kwargs":
            a, b = parse_env_kwargs(a), parse_env_kwargs(b)
        if a != b:
            out.append(f"{f.name}: saved {a!r}, given {b!r}")
    return out


def config_env(config: PPOConfig):
    """The functional env a config trains on: ``envs.make_functional(config.env, **env_kwargs)``."""
    import envs

    return envs.make_functional(config.env, **parse_env_kwargs(config.env_kwargs))
