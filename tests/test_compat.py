"""Work-arounds of l2r_jax.compat: each one needed, and in effect."""

import os
import subprocess
import sys
from pathlib import Path

from l2r_jax.compat import XLA_CPU_FLAG

ROOT = Path(__file__).parent.parent

ROLLOUT_512 = """
import jax, l2r_jax
env = l2r_jax.RunEnv()
state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), 512))
def body(s, k):
    return jax.vmap(env.step)(s, jax.random.uniform(k, (512, 18))), None
state, _ = jax.jit(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, 2)))(state, jax.random.PRNGKey(1))
print(int(state.info["steps"].sum()))
"""


def test_importing_l2r_jax_sets_the_xla_cpu_flag():
    assert XLA_CPU_FLAG in os.environ["XLA_FLAGS"]


def test_batched_scan_of_512_envs_finishes_on_cpu():
    """Without the flag this rollout never returned on 2 cores (jaxlib 0.10.2)."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", ROLLOUT_512], env={**env, "JAX_PLATFORMS": "cpu"},
                         cwd=ROOT, capture_output=True, text=True, timeout=600, check=True)
    assert out.stdout.split()[-1] == str(512 * 2)


def test_warns_when_jax_started_first():
    code = "import jax; jax.numpy.zeros(1).block_until_ready(); import warnings; warnings.simplefilter('error'); import l2r_jax"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True)
    assert out.returncode != 0 and "not in effect" in out.stderr
