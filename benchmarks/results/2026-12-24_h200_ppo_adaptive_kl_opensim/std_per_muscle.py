"""Each muscle's std of a PPO policy file's Gaussian (before its tanh: softplus + brax's floor
0.001) over the states of its own deterministic episodes: 16 envs in MJX for 300 control steps.

    python std_per_muscle.py POLICY.npz
"""

import sys

import jax
import jax.numpy as jnp
import numpy as np

from l2r_jax.envs.task import EnvConfig
from l2r_jax.envs.wrappers import make_env
from l2r_jax.names import MUSCLE_NAMES
from l2r_jax.policy import ACTIVATIONS, load_policy

BRAX_MIN_STD = 0.001

policy = load_policy(sys.argv[1])
env = make_env(EnvConfig(**policy.env), auto_reset=False)
activation = ACTIVATIONS[policy.activation]


def outputs(obs):
    """The policy network's 36 outputs: 18 means, 18 std parameters (before the tanh)."""
    x = (obs - policy.obs_mean) / policy.obs_std
    for w, b in policy.layers[:-1]:
        x = activation(x @ w + b)
    w, b = policy.layers[-1]
    return x @ w + b


state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 16))
step = jax.jit(jax.vmap(env.step))
stds, means = [], []
for _ in range(300):
    out = outputs(np.asarray(state.obs))
    mean, std = out[:, :18], np.logaddexp(0.0, out[:, 18:]) + BRAX_MIN_STD
    alive = ~np.asarray(state.done, bool)
    stds.append(std[alive])
    means.append(mean[alive])
    state = step(state, jnp.asarray((np.tanh(mean) + 1) / 2))
stds, means = np.concatenate(stds), np.concatenate(means)
print(f"{len(stds)} states\n\n| muscle | median std | smallest std | median abs mean |\n|---|---:|---:|---:|")
for i, name in enumerate(MUSCLE_NAMES):
    print(
        f"| {name} | {np.median(stds[:, i]):.3f} | {stds[:, i].min():.4f} | {np.median(np.abs(means[:, i])):.2f} |"
    )
