"""XLA:CPU's fusion emitters on and off: compile time and speed of RunEnv's batched step on CPU.

    python benchmarks/cpu_compile.py                  # 8 and 256 envs, 2 rounds
    python benchmarks/cpu_compile.py --num-envs 8 --rounds 3 --json /tmp/c.json

``l2r_jax`` turns the emitters off on import (``l2r_jax.compat``); this measures why. Each
setting runs in its own process (XLA reads ``XLA_FLAGS`` when JAX starts), the settings in
turn, ``--rounds`` times, so that a slow spell of a shared host shows as spread rather than as
a difference. "compile" is the first call of a jitted scan of ``--steps`` batched control steps
(tracing, compiling and one run); "control steps/s" the best of 3 runs after it.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

SETTINGS = {
    "fusion emitters on (jaxlib's default)": "--xla_cpu_use_fusion_emitters=true",
    "fusion emitters off (l2r_jax's)": "--xla_cpu_use_fusion_emitters=false",
}

CHILD = """
import json, sys
import l2r_jax
from speed import mjx_rate
env = l2r_jax.RunEnv()
for n in map(int, sys.argv[2:]):
    rate, compile_s, _ = mjx_rate(env, n, int(sys.argv[1]))
    print(json.dumps({"num_envs": n, "compile_s": compile_s, "steps_per_s": rate}), flush=True)
"""


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[8, 256])
    p.add_argument("--steps", type=int, default=20, help="control steps per timed scan")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--json", help="write the rows here")
    args = p.parse_args()
    from l2r_jax.compat import XLA_CPU_FLAGS, jaxlib_version
    from l2r_jax.training.system import cpu_model

    if (
        SETTINGS["fusion emitters off (l2r_jax's)"] not in XLA_CPU_FLAGS
    ):  # compat sets it where jaxlib knows it
        sys.exit(
            f"cpu_compile.py: jaxlib {'.'.join(map(str, jaxlib_version()))} has no "
            "--xla_cpu_use_fusion_emitters flag (XLA aborts on it); this compares its settings below jaxlib 0.11"
        )

    print(f"{cpu_model()}, {os.cpu_count()} CPUs; a scan of {args.steps} control steps\n")
    print("| setting | round | num_envs | compile (s) | control steps/s |")
    print("|---|---:|---:|---:|---:|")
    rows = []
    for r in range(args.rounds):
        for label, flag in SETTINGS.items():
            env = {**os.environ, "XLA_FLAGS": flag, "JAX_PLATFORMS": "cpu"}  # l2r_jax adds its other flags
            out = subprocess.run(
                [sys.executable, "-c", CHILD, str(args.steps), *map(str, args.num_envs)],
                env=env,
                capture_output=True,
                text=True,
                check=True,
            )
            for line in (ln for ln in out.stdout.splitlines() if ln.startswith("{")):  # MJX prints notes too
                row = {"setting": label, "round": r + 1, **json.loads(line)}
                rows.append(row)
                print(
                    f"| {label} | {r + 1} | {row['num_envs']} | {row['compile_s']:.1f} | {row['steps_per_s']:,.0f} |",
                    flush=True,
                )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
