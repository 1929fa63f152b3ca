"""The 2017 environment: its task (observation, reward, obstacles), the model it steps, and the
two envs that step it, batched in MJX (``mjx_env.RunEnv``) and one by one in C MuJoCo
(``cpu_env.CpuRunEnv``), with the wrappers training uses."""
