"""Work-arounds for bugs and slow paths of the pinned stack. Each is tested; remove it when a
fixed release is pinned.

XLA:CPU flags, set in ``XLA_FLAGS`` when ``l2r_jax`` is imported (XLA reads them when JAX starts
its CPU backend; a flag the user's ``XLA_FLAGS`` already names is left as the user set it):

- deadlock (jaxlib 0.10.2): a jitted ``lax.scan`` over batched MJX steps of 512 or more envs
  never returns on a 2-core CPU (every XLA thread parked on a futex; 128 envs run). Turning off
  the concurrency-optimized scheduler avoids it.
- slow compiles (jaxlib 0.10.2): with XLA:CPU's fusion emitters, its default, off, the env's
  batched step compiles in 21 to 28 % less time, into code as fast within 6 %
  (``benchmarks/cpu_compile.py``).
  Compiling is most of a CPU test run and of a short CPU training run. jaxlib 0.11 (0.11.2 seen)
  knows no such flag, and XLA aborts a process whose ``XLA_FLAGS`` hold a flag it does not know
  ("Unknown flag in XLA_FLAGS"), on a GPU machine too: the flag is set below jaxlib 0.11 only.

brax 0.14.2 on jax >= 0.10: brax's PPO calls ``jax.device_put_replicated``, which jax 0.10
removed; ``install_jax_shims_for_brax`` (called by ``l2r_jax.agents.ppo``) puts a faithful one back.

mujoco-mjx 3.17.0 without warp: ``mujoco.mjx.warp`` (imported by ``mujoco.mjx``, hence by
``brax``) prints "Failed to import warp: No module named 'warp'" and the same for mujoco_warp on
stdout, though warp is an optional backend l2r_jax does not use. ``quiet_mjx_warp_import``
(installed when ``l2r_jax`` is imported; it imports nothing) drops exactly those two lines; any
other (warp installed but broken, ...) is printed as before, and import errors still raise.
Remove it once a mujoco-mjx release that stays quiet without warp is pinned.
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import io
import os
import sys
import warnings


def jaxlib_version() -> tuple[int, int]:
    """The installed jaxlib's (major, minor), from its package metadata (without importing it)."""
    from importlib.metadata import version

    major, minor = version("jaxlib").split(".")[:2]
    return int(major), int(minor)


def xla_cpu_flags(jaxlib: tuple[int, int]) -> tuple[str, ...]:
    """The work-around flags for a jaxlib (major, minor): only flags that it knows."""
    fusion = ("--xla_cpu_use_fusion_emitters=false",) if jaxlib < (0, 11) else ()
    return ("--xla_cpu_enable_concurrency_optimized_scheduler=false", *fusion)


XLA_CPU_FLAGS = xla_cpu_flags(jaxlib_version())


def _flag_name(flag: str) -> str:
    return flag.lstrip("-").split("=", 1)[0]


def apply_xla_cpu_flags() -> None:
    """Add each of ``XLA_CPU_FLAGS`` that ``XLA_FLAGS`` does not name yet; warn if JAX has started."""
    flags = os.environ.get("XLA_FLAGS", "")
    missing = [f for f in XLA_CPU_FLAGS if _flag_name(f) not in flags]
    if not missing:
        return  # in effect, or the user chose
    os.environ["XLA_FLAGS"] = " ".join([flags, *missing]).strip()
    if "jax" in sys.modules:
        from jax._src import xla_bridge

        initialized = getattr(xla_bridge, "backends_are_initialized", None)  # private: may go away
        if initialized is not None and initialized():
            warnings.warn(
                f"JAX was initialized before l2r_jax was imported, so {' '.join(missing)} (work-arounds "
                "for an XLA:CPU deadlock with >= 512 envs and for slow compiles) are not in effect; "
                "import l2r_jax first or put them in XLA_FLAGS.",
                RuntimeWarning,
                stacklevel=3,
            )


# --- brax 0.14.2 on jax >= 0.10 ---------------------------------------------------------------

PMAP_AXIS = "i"  # brax.training's pmap axis name (ppo/sac/apg train.py: _PMAP_AXIS_NAME)


def device_put_replicated(x, devices, *, axis_name: str = PMAP_AXIS):
    """``x`` (a pytree) on each of ``devices``, stacked along a new leading device axis: leaf
    shape ``(len(devices), *shape)``, slice ``i`` on ``devices[i]``, as ``jax.device_put_replicated``
    of jax <= 0.9 did; with public APIs only (a 1-D mesh over ``devices``, leaves sharded along it).

    The mesh axis is named ``axis_name``, by default brax's pmap axis "i": the new ``jax.pmap``
    (jit over shard_map) keys its compilation cache on the input shardings, mesh axis names
    included, and its outputs live on a mesh named after its ``axis_name``. A differently named
    mesh (jax's own "_device_put_replicated") makes brax's second training epoch miss the cache
    and compile again (measured: twice ~50 s for a tiny RunEnv PPO on this CPU)."""
    from collections.abc import Sequence

    import jax
    import numpy as np

    if not isinstance(devices, Sequence) or not devices:
        raise ValueError("`devices` argument to `device_put_replicated must be a non-empty sequence.")
    sharding = jax.sharding.NamedSharding(
        jax.sharding.Mesh(np.array(devices), (axis_name,)), jax.sharding.PartitionSpec(axis_name)
    )

    def put(leaf):
        import jax.numpy as jnp

        stack = jnp.stack if isinstance(leaf, jax.Array) else np.stack
        return jax.device_put(stack([leaf] * len(devices)), sharding)

    return jax.tree.map(put, x)


def install_jax_shims_for_brax() -> list[str]:
    """Give ``jax`` the attributes brax 0.14.2's training code calls and jax >= 0.10 removed;
    returns the names installed (none when this jax has them, so calling it again is a no-op).

    brax 0.14.2's ``ppo.train`` (also ``sac``, ``apg`` and ``brax.training.pmap.bcast_local_devices``)
    replicates its training state with ``jax.device_put_replicated``, deprecated in jax 0.8.1 and
    removed from the namespace in 0.10 (AttributeError). Nothing else on PPO's path (rollouts,
    SGD, brax's evaluator, ``pmap.assert_is_replicated``) breaks on jax 0.10.2: ``tests/test_ppo.py``
    runs ``ppo.train`` end to end. ``l2r_jax.agents.ppo.train_ppo`` calls this. Remove it (and that call)
    once a brax release that no longer calls ``jax.device_put_replicated`` is pinned.
    """
    import jax

    installed = []
    try:
        jax.device_put_replicated  # noqa: B018  (jax's deprecation __getattr__ raises once removed)
    except AttributeError:
        jax.device_put_replicated = device_put_replicated
        installed.append("device_put_replicated")
    return installed


# --- mujoco-mjx 3.17.0 without warp ---------------------------------------------------------------

MJX_WARP = "mujoco.mjx.warp"
MJX_WARP_MISSING = (  # what mujoco.mjx.warp prints when warp is not installed: nothing is wrong
    "Failed to import warp: No module named 'warp'",
    "Failed to import mujoco_warp: No module named 'warp'",
)


class _QuietLoader(importlib.abc.Loader):
    """``loader`` with the ``harmless`` lines its module prints on stdout while it runs dropped;
    other lines are printed after it ran (or raised), exceptions propagate."""

    def __init__(self, loader, harmless: tuple[str, ...]):
        self._loader, self._harmless = loader, harmless

    def __getattr__(self, name):  # get_data, get_filename, get_resource_reader, ...
        return getattr(self._loader, name)

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        out = io.StringIO()
        try:
            with contextlib.redirect_stdout(out):
                self._loader.exec_module(module)
        finally:
            kept = [
                line for line in out.getvalue().splitlines(True) if line.rstrip("\n") not in self._harmless
            ]
            sys.stdout.write("".join(kept))


class QuietImport(importlib.abc.MetaPathFinder):
    """A ``sys.meta_path`` finder that finds module ``name`` as the path finder does and runs it
    with the ``harmless`` lines it prints dropped (``_QuietLoader``); it finds nothing else."""

    def __init__(self, name: str, harmless: tuple[str, ...]):
        self.name, self.harmless = name, harmless

    def find_spec(self, fullname, path, target=None):
        if fullname != self.name:
            return None
        spec = importlib.machinery.PathFinder.find_spec(fullname, path, target)
        if spec is None or spec.loader is None:
            return spec
        spec.loader = _QuietLoader(spec.loader, self.harmless)
        return spec


def quiet_mjx_warp_import() -> None:
    """Drop ``MJX_WARP_MISSING`` from what ``mujoco.mjx.warp`` prints when it is first imported
    (by ``mujoco.mjx``, ``brax``); a no-op once it is imported or the finder is installed."""
    if MJX_WARP in sys.modules or any(
        isinstance(f, QuietImport) and f.name == MJX_WARP for f in sys.meta_path
    ):
        return
    sys.meta_path.insert(0, QuietImport(MJX_WARP, MJX_WARP_MISSING))
