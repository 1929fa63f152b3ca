"""Work-arounds for bugs of the pinned stack. Each is tested; remove it when a fixed release is pinned.

XLA:CPU deadlock (jaxlib 0.10.2): a jitted ``lax.scan`` over batched MJX steps of 512 or more
envs never returns on a 2-core CPU (every XLA thread parked on a futex; 128 envs run). Turning
off XLA:CPU's concurrency-optimized scheduler avoids it. The flag must be in ``XLA_FLAGS``
before JAX starts its CPU backend, so ``l2r_jax`` sets it on import.
"""

from __future__ import annotations

import os
import sys
import warnings

XLA_CPU_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"


def apply_xla_cpu_workaround() -> None:
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_enable_concurrency_optimized_scheduler" in flags:
        return  # the user chose
    os.environ["XLA_FLAGS"] = f"{flags} {XLA_CPU_FLAG}".strip()
    if "jax" in sys.modules:
        from jax._src import xla_bridge

        initialized = getattr(xla_bridge, "backends_are_initialized", None)  # private: may go away
        if initialized is not None and initialized():
            warnings.warn(
                f"JAX was initialized before l2r_jax was imported, so {XLA_CPU_FLAG} (a work-around "
                "for an XLA:CPU deadlock with >= 512 envs) is not in effect; import l2r_jax first "
                "or put it in XLA_FLAGS.", RuntimeWarning, stacklevel=3)
