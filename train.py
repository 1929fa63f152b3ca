"""Train a Learning-to-Run policy: ``python train.py [key=value ...]`` (Hydra overrides).

    python train.py                                   # CPU demo: DDPG (report preset), 16 envs, 20k steps
    python train.py algo=ddpg num_envs=1024 total_steps=20_000_000
    python train.py algo=ppo num_envs=4096 total_steps=100_000_000
    python train.py algo=ddpg_report env.obs=raw41 env.difficulty=2 run_dir=runs/d2
    python train.py resume=runs/d2 total_steps=40_000_000   # continue from the last checkpoint

The keys, presets and resume: ``l2r_jax.training.cli`` (``docs/training.md``).
"""

from l2r_jax.training.cli import main

if __name__ == "__main__":
    main()
