"""OpenSim 4.6 control steps/s of ReferenceEnv from the reset of seed 0, 60 steps of constant excitation, difficulty 0 and 2."""

import time

import numpy as np

from l2r_jax.opensim.reference import ReferenceEnv

for settings in ({}, {"difficulty": 2, "max_obstacles": 10}):
    env = ReferenceEnv(**settings)
    for exc in (0.0, 0.3):
        env.reset(seed=0)
        t = time.perf_counter()
        n = 0
        for _ in range(60):
            _, _, done, _ = env.step(np.full(18, exc))
            n += 1
            if done:
                break
        dt = time.perf_counter() - t
        print(settings, exc, n, f"{n / dt:.1f} steps/s", flush=True)
