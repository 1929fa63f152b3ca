"""Where a control step of the ``opensim`` physics spends its time, and the memory it needs per env.

    python benchmarks/stages.py                                  # 1,024 envs, difficulty 0
    python benchmarks/stages.py --num-envs 16384 --difficulty 2 --max-obstacles 10 --largest

Times, batched over ``--num-envs`` envs (``jax.vmap`` under ``jax.jit``, the best of
``--repeats`` calls after one compiling call), from states 20 random-excitation control steps
after a reset:

- each stage of ``RunEnv.opensim_stages`` alone, from the states the stages before it leave,
  reading what it needs and writing only what it computes (so the stages' sum can differ from the
  physics step, where XLA fuses across them);
- the physics step alone; ``RunEnv.simulate`` (the control step's ``n_substeps`` physics steps in
  a scan, and the kinematics after them); the control step (``RunEnv.step``), whose remainder is
  the observation, reward, episode end and auto-reset.

Memory: XLA's own accounting of the compiled control step (``memory_analysis``: arguments,
outputs, temporaries) divided by num_envs; with ``--largest`` on a GPU, num_envs doubles from
``--largest-from`` (2 x ``--num-envs`` by default) until a control step no longer fits on the card,
and the largest that ran is reported, with each size's control steps/s. Prints markdown tables;
``--json`` also writes them.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
from speed import device_header

import l2r_jax

WARM_STEPS = 20  # control steps between the reset and the timed states


def timed(fn, *args, repeats: int) -> float:
    """Best wall time (s) of ``fn(*args)`` over ``repeats`` calls, after one (compiling) call."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def batched_step(env: l2r_jax.RunEnv):
    """``jax.jit(jax.vmap(env.step))``: one for the warm-up, the timing and the memory accounting,
    which then share its compiled programs (a new jit of the same function compiles again)."""
    return jax.jit(jax.vmap(env.step))


def batch(env: l2r_jax.RunEnv, step, num_envs: int, seed: int = 0):
    """(states, actions): ``num_envs`` envs ``WARM_STEPS`` random-excitation control steps (``step``,
    ``batched_step``'s) after a reset, and random excitations for the timed step."""
    key = jax.random.PRNGKey(seed)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(key, num_envs))
    for i in range(WARM_STEPS):
        state = step(state, jax.random.uniform(jax.random.fold_in(key, i), (num_envs, env.action_size)))
    return state, jax.random.uniform(jax.random.fold_in(key, WARM_STEPS), (num_envs, env.action_size))


def stage_rows(env: l2r_jax.RunEnv, step, state, action, repeats: int) -> list[dict]:
    """Rows (stage, s per call) of each stage alone, from the states the stages before it leave;
    the physics step alone; the control step's physics (``RunEnv.simulate``), its rest, and the
    control step (``step``, ``batched_step``'s)."""
    course = state.info["course"]

    def stage_fn(k: int):
        def one(carry, a, c):
            out = env.opensim_stages(env.mjx_model, a, c)[k][1](carry)
            return {key: v for key, v in out.items() if key not in carry or v is not carry[key]}  # its writes

        return jax.jit(jax.vmap(one))

    def physics_step(data, a, c):
        return env.opensim_substep(env.mjx_model, a, c)(data)

    first = jax.tree.map(lambda x: x[0], course)
    names = [name for name, _ in env.opensim_stages(env.mjx_model, action[0], first)]
    carry, rows = {"data": state.pipeline_state}, []
    for k, name in enumerate(names):
        fn = stage_fn(k)
        rows.append({"stage": name, "s": timed(fn, carry, action, course, repeats=repeats)})
        carry = {**carry, **fn(carry, action, course)}
    rows.append(
        {
            "stage": "physics step alone (the stages together)",
            "s": timed(
                jax.jit(jax.vmap(physics_step)), state.pipeline_state, action, course, repeats=repeats
            ),
        }
    )
    simulate = jax.jit(jax.vmap(env.simulate))
    physics = timed(simulate, state.pipeline_state, action, course, repeats=repeats)
    control = timed(step, state, action, repeats=repeats)
    rows.append(
        {"stage": f"{env.n_substeps} physics steps and the kinematics after (RunEnv.simulate)", "s": physics}
    )
    rows.append({"stage": "observation, reward, episode end, auto-reset (the rest)", "s": control - physics})
    rows.append({"stage": "control step (RunEnv.step)", "s": control})
    return rows


def memory_per_env(step, state, action) -> dict:
    """XLA's memory accounting of the compiled batched control step (``step``, ``batched_step``'s),
    in bytes, total and per env."""
    num_envs = action.shape[0]
    mem = step.lower(state, action).compile().memory_analysis()
    total = (
        mem.argument_size_in_bytes
        + mem.output_size_in_bytes
        - mem.alias_size_in_bytes
        + mem.temp_size_in_bytes
    )
    return {
        "num_envs": num_envs,
        "argument_bytes": mem.argument_size_in_bytes,
        "output_bytes": mem.output_size_in_bytes,
        "alias_bytes": mem.alias_size_in_bytes,
        "temp_bytes": mem.temp_size_in_bytes,
        "total_bytes": total,
        "bytes_per_env": total / num_envs,
    }


def largest_num_envs(env: l2r_jax.RunEnv, step, start: int, repeats: int) -> dict:
    """Double num_envs from ``start`` until a batched control step (``step``, from fresh resets:
    the same shapes as later states) fails for lack of device memory; each size that ran is printed
    as it runs, with its control steps/s (the best of ``repeats`` calls). The largest that ran, the
    first that failed, the rates and the device's memory limit."""
    limit = (jax.devices()[0].memory_stats() or {}).get("bytes_limit")
    n, largest, rates = start, None, {}
    reset = jax.jit(jax.vmap(env.reset))
    while True:
        try:
            state = reset(jax.random.split(jax.random.PRNGKey(0), n))
            action = jax.random.uniform(jax.random.PRNGKey(1), (n, env.action_size))
            rates[n] = n / timed(step, state, action, repeats=repeats)
        except Exception as e:  # XLA reports running out of memory as RESOURCE_EXHAUSTED
            if "RESOURCE_EXHAUSTED" not in str(e) and "out of memory" not in str(e).lower():
                raise
            return {
                "largest_num_envs": largest,
                "failed_at": n,
                "control_steps_per_s": rates,
                "device_bytes_limit": limit,
            }
        print(f"{n:,} envs ran: {rates[n]:,.0f} control steps/s", flush=True)
        largest, n = n, 2 * n
        del state, action


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--difficulty", type=int, choices=(0, 1, 2), default=0)
    p.add_argument("--max-obstacles", type=int, default=3)
    p.add_argument("--repeats", type=int, default=5, help="timed calls per row (the best counts)")
    p.add_argument(
        "--largest", action="store_true", help="also find the largest num_envs that fits (GPU; doubling)"
    )
    p.add_argument(
        "--largest-from", type=int, help="where --largest's doubling starts (default: 2 x --num-envs)"
    )
    p.add_argument("--json", help="write the tables here")
    args = p.parse_args()
    if args.num_envs < 1 or args.repeats < 1 or (args.largest_from is not None and args.largest_from < 1):
        p.error("--num-envs, --repeats and --largest-from must be >= 1")
    name, header = device_header()
    print(f"{header}; difficulty {args.difficulty}, max_obstacles {args.max_obstacles}", flush=True)
    env = l2r_jax.RunEnv(difficulty=args.difficulty, max_obstacles=args.max_obstacles)
    step = batched_step(env)
    state, action = batch(env, step, args.num_envs)
    rows = stage_rows(env, step, state, action, args.repeats)
    control = rows[-1]["s"]
    print(f"\n| stage ({args.num_envs:,} envs) | ms per call | of the control step |")
    print("|---|---:|---:|")
    for r in rows:
        print(f"| {r['stage']} | {1e3 * r['s']:.3f} | {r['s'] / control:.1%} |")
    print(f"\ncontrol steps/s: {args.num_envs / control:,.0f}")
    memory = memory_per_env(step, state, action)
    print(
        f"memory of the compiled control step: {memory['total_bytes'] / 2**20:,.1f} MiB "
        f"({memory['bytes_per_env'] / 1024:,.1f} KiB per env: arguments {memory['argument_bytes']:,} B, "
        f"outputs {memory['output_bytes']:,} B, temporaries {memory['temp_bytes']:,} B)",
        flush=True,
    )
    out = {
        "device": name,
        "num_envs": args.num_envs,
        "difficulty": args.difficulty,
        "stages": rows,
        "memory": memory,
    }
    if args.largest:
        if jax.default_backend() != "gpu":
            print("--largest: only on a GPU (a CPU host's memory is not the card's); skipped")
        else:
            del state, action
            out["largest"] = largest_num_envs(env, step, args.largest_from or 2 * args.num_envs, args.repeats)
            print(f"largest num_envs that ran: {out['largest']}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
