"""The value network of a PPO checkpoint on rollouts of its own stochastic policy.

    python value_check.py RUN_DIR ENV_STEPS

RUN_DIR: a run of the ``ppo`` preset's networks (4 x 128 policy, 5 x 256 value, transformed57);
prints, every 20 control steps of 1,024 envs (and wherever a value passes 1e3), the values' min,
median and max, and the largest normalized observation entry of the env with the largest value.
"""

import sys
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp
from brax.training.acme import running_statistics

from l2r_jax.agents import ppo
from l2r_jax.envs.wrappers import make_env
from l2r_jax.training import checkpoints


def main(run: Path, env_steps: int, num_envs: int = 1024, control_steps: int = 300):
    cfg = ppo.PRESETS["ppo"]
    with ocp.CheckpointManager((run / "checkpoints").absolute()) as manager:
        template = lambda: {"params": ppo.init_params(cfg, 57), "wall_s": 0.0}  # noqa: E731
        normalizer, policy_params, value_params = checkpoints.restore(manager, env_steps, template)["params"]
    nets = ppo.network_factory(cfg)(57, 18, preprocess_observations_fn=running_statistics.normalize)
    env = make_env(obs="transformed57")
    act = ppo.make_inference(cfg, 57)((normalizer, policy_params), deterministic=False)
    reset, step = jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(ppo.UnitActions(env).step))
    value = jax.jit(lambda obs: nets.value_network.apply(normalizer, value_params, obs))
    state = reset(jax.random.split(jax.random.PRNGKey(2), num_envs))
    key = jax.random.PRNGKey(3)
    for i in range(control_steps):
        key, k = jax.random.split(key)
        state = step(state, act(state.obs, k)[0])
        v = np.asarray(value(state.obs))
        if i % 20 == 0 or np.abs(v).max() > 1e3:
            j = int(np.abs(v).argmax())
            x = np.abs(np.asarray(running_statistics.normalize(state.obs, normalizer))[j])
            print(
                f"step {i}: values min {v.min():.1f} median {np.median(v):.1f} max {v.max():.1f}; "
                f"that env's largest normalized entry {int(x.argmax())}: {x.max():.2f}"
            )


if __name__ == "__main__":
    main(Path(sys.argv[1]), int(sys.argv[2]))
