"""l2r_jax: the NIPS 2017 Learning-to-Run environment on MuJoCo MJX.

``RunEnv`` and friends are imported on first use, so that tools such as
``python -m l2r_jax.convert`` do not import JAX and MJX.
"""

from l2r_jax.compat import apply_xla_cpu_flags, quiet_mjx_warp_import

apply_xla_cpu_flags()
quiet_mjx_warp_import()  # mujoco.mjx's messages of its optional warp backend, when warp is absent

_EXPORTS = {
    "RunEnv": "l2r_jax.envs.mjx_env",
    "Course": "l2r_jax.envs.mjx_env",
    "EnvConfig": "l2r_jax.envs.task",
    "observation": "l2r_jax.envs.task",
    "obstacles_2017": "l2r_jax.envs.obstacles",
}
__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        import importlib

        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'l2r_jax' has no attribute {name!r}")
