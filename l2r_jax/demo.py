"""A batched rollout of RunEnv with random excitations: the quickest check that everything works
(timings: ``benchmarks/throughput.py``).

    python -m l2r_jax.demo --num-envs 64 --steps 200 --difficulty 2
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

import l2r_jax


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=200, help="control steps (10 ms each)")
    p.add_argument("--difficulty", type=int, default=0, choices=(0, 1, 2))
    p.add_argument("--max-obstacles", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.num_envs < 1 or args.steps < 1:
        p.error("--num-envs and --steps must be positive")
    env = l2r_jax.RunEnv(difficulty=args.difficulty, max_obstacles=args.max_obstacles)

    @jax.jit
    def rollout(state, key):
        def body(s, k):
            s = jax.vmap(env.step)(s, jax.random.uniform(k, (args.num_envs, env.action_size)))
            return s, (s.reward, s.done, s.info["nonfinite_sim"])

        return jax.lax.scan(body, state, jax.random.split(key, args.steps))

    key_reset, key_act = jax.random.split(jax.random.PRNGKey(args.seed))
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(key_reset, args.num_envs))
    state, (reward, done, nonfinite) = jax.block_until_ready(rollout(state, key_act))
    episodes = int(jnp.sum(done))
    print(f"{jax.devices()[0].device_kind}: {args.num_envs} envs x {args.steps} steps of random excitations")
    print(
        f"episodes ended: {episodes}; mean reward per env: {float(jnp.mean(jnp.sum(reward, 0))):.3f} m; "
        f"non-finite simulations: {int(jnp.sum(nonfinite))}"
    )


if __name__ == "__main__":
    main()
