"""training.evaluate's command line: --env-kwargs over a committed policy's saved task arguments."""

import json

import pytest

from training import evaluate as ev
from training.ppo import parse_env_kwargs

POLICY = "benchmarks/policies/SpaceArm_cpu16"  # trained on SpaceArmResidual with residual_reach_fade 0.1


class Captured(Exception):
    pass


def test_env_kwargs_are_merged_over_the_policys_saved_ones(monkeypatch):
    seen = {}

    def capture(system, env, episodes, seed, policy, *args, **kwargs):
        seen.update(system=system, env=env, episodes=episodes, cfg=policy[1])
        raise Captured

    monkeypatch.setattr(ev, "evaluate", capture)
    with pytest.raises(Captured):
        ev.main(["--env", "SpaceArm", "--episodes", "2", "--policy", POLICY,
                 "--env-kwargs", json.dumps({"residual_reach_fade": 0.0})])
    cfg = seen["cfg"]
    assert cfg.env == "SpaceArmResidual"
    assert parse_env_kwargs(cfg.env_kwargs)["residual_reach_fade"] == 0.0
    assert type(seen["env"]).__name__ == "SpaceArmEnv" and seen["episodes"] == 2
    # without the flag the policy runs with what it was trained with
    with pytest.raises(Captured):
        ev.main(["--env", "SpaceArm", "--episodes", "2", "--policy", POLICY])
    assert parse_env_kwargs(seen["cfg"].env_kwargs) == {"residual_reach_fade": 0.1}


def test_bad_env_kwargs_name_the_flag(capsys):
    with pytest.raises(SystemExit):
        ev.main(["--env", "SpaceArm", "--env-kwargs", "[1, 2]"])
    assert "--env-kwargs" in capsys.readouterr().err
    with pytest.raises(TypeError, match="no_such_option"):
        ev.main(["--env", "SpaceArm", "--env-kwargs", '{"no_such_option": 1}'])
