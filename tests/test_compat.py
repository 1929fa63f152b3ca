"""Work-arounds of l2r_jax.compat: each one needed, and in effect (or faithful, for the jax shim)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from l2r_jax.compat import XLA_CPU_FLAGS, xla_cpu_flags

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


def test_importing_l2r_jax_sets_the_xla_cpu_flags():
    assert all(flag in os.environ["XLA_FLAGS"].split() for flag in XLA_CPU_FLAGS)


def test_a_flag_the_user_set_is_left_as_set():
    code = "import os, l2r_jax; print(os.environ['XLA_FLAGS'])"
    mine, *others = XLA_CPU_FLAGS
    users = mine.replace("=false", "=true")
    env = {**os.environ, "XLA_FLAGS": users}
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, check=True
    )
    flags = out.stdout.split()
    assert users in flags and mine not in flags and all(f in flags for f in others)


def test_only_flags_the_installed_jaxlib_knows():
    """jaxlib 0.11 dropped the fusion-emitter flag; XLA aborts on a flag it does not know."""
    assert "--xla_cpu_use_fusion_emitters=false" in xla_cpu_flags((0, 10))
    assert not any("fusion_emitters" in f for f in xla_cpu_flags((0, 11)))
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", "import l2r_jax, jax; print(jax.devices()[0].platform)"],
        env={**env, "JAX_PLATFORMS": "cpu"},
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0 and out.stdout.split()[-1] == "cpu", out.stderr[-2000:]


def test_batched_scan_of_512_envs_finishes_on_cpu():
    """Without the scheduler flag this rollout never returned on 2 cores (jaxlib 0.10.2)."""
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", ROLLOUT_512],
        env={**env, "JAX_PLATFORMS": "cpu"},
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    assert out.stdout.split()[-1] == str(512 * 2)


def test_warns_when_jax_started_first():
    code = "import jax; jax.numpy.zeros(1).block_until_ready(); import warnings; warnings.simplefilter('error'); import l2r_jax"
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True)
    assert out.returncode != 0 and "not in effect" in out.stderr


# -- brax 0.14.2 on jax >= 0.10: jax.device_put_replicated ---------------------------------------


def test_device_put_replicated_stacks_a_pytree_onto_the_local_devices():
    import jax
    import jax.numpy as jnp
    import numpy as np

    from l2r_jax.compat import device_put_replicated

    devices = jax.local_devices()
    n = len(devices)
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "step": jnp.int32(7), "lr": 0.5, "np": np.ones(4, np.int8)}
    out = device_put_replicated(tree, devices)
    assert jax.tree.structure(out) == jax.tree.structure(tree)
    for key, shape in (("w", (n, 2, 3)), ("step", (n,)), ("lr", (n,)), ("np", (n, 4))):
        assert out[key].shape == shape, key
        for i in range(n):
            np.testing.assert_array_equal(out[key][i], tree[key])
        assert [
            s.device for s in sorted(out[key].addressable_shards, key=lambda s: s.index[0].start or 0)
        ] == devices
    assert out["w"].dtype == jnp.float32 and out["step"].dtype == jnp.int32 and out["np"].dtype == np.int8
    # what jax.pmap takes: a pmapped step over it sees one slice per device
    bumped = jax.pmap(lambda t: jax.tree.map(lambda x: x + 1, t), axis_name="i")(out)
    np.testing.assert_array_equal(bumped["w"][n - 1], tree["w"] + 1)
    with pytest.raises(ValueError, match="non-empty sequence"):
        device_put_replicated(tree, [])


def test_replicated_state_does_not_make_brax_pmap_compile_twice():
    """The new jax.pmap keys its cache on input shardings: state replicated onto a mesh named like
    brax's pmap axis ("i") is what the pmap returns, so the second epoch reuses the first's program."""
    import logging

    import jax
    import jax.numpy as jnp

    from l2r_jax.compat import device_put_replicated

    def compiles(axis_name):
        messages = []
        handler = logging.Handler()
        handler.emit = lambda record: messages.append(record.getMessage())
        epoch = jax.pmap(lambda s: s * 2, axis_name="i", donate_argnums=(0,))
        state = device_put_replicated(jnp.ones(3), jax.local_devices(), axis_name=axis_name)
        logging.getLogger("jax").addHandler(handler)
        try:
            with jax.log_compiles(True):
                for _ in range(3):
                    state = epoch(state)
        finally:
            logging.getLogger("jax").removeHandler(handler)
        return sum(m.startswith("Compiling") for m in messages)

    assert compiles("i") == 1
    assert compiles("_device_put_replicated") == 2  # jax's own old axis name: why the shim names it "i"


def test_brax_shim_is_installed_only_when_jax_lacks_it(monkeypatch):
    import jax

    from l2r_jax import compat

    monkeypatch.delattr(jax, "device_put_replicated", raising=False)  # jax >= 0.10 raises on access anyway
    assert compat.install_jax_shims_for_brax() == ["device_put_replicated"]
    assert jax.device_put_replicated is compat.device_put_replicated
    assert compat.install_jax_shims_for_brax() == []  # already there

    def native(x, devices):
        return x

    monkeypatch.setattr(jax, "device_put_replicated", native, raising=False)
    assert compat.install_jax_shims_for_brax() == [] and jax.device_put_replicated is native


def test_brax_replication_works_with_the_shim():
    import jax
    import jax.numpy as jnp
    from brax.training import pmap

    from l2r_jax import compat

    compat.install_jax_shims_for_brax()
    out = pmap.bcast_local_devices({"x": jnp.ones(3)}, jax.local_device_count())
    assert out["x"].shape == (jax.local_device_count(), 3)
    pmap.assert_is_replicated(out)


# -- mujoco-mjx 3.17.0 without warp: its import messages -------------------------------------------


def test_importing_the_mjx_env_prints_no_warp_messages():
    """What train.py imports (brax, mujoco.mjx) says nothing of the optional warp backend it lacks."""
    code = "import importlib.util, l2r_jax.envs.mjx_env; print(importlib.util.find_spec('warp') is None)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    if out.stdout.split()[-1] != "True":
        pytest.skip("warp is installed here")
    assert "Failed to import" not in out.stdout + out.stderr, out.stdout + out.stderr


def test_quiet_import_drops_only_the_harmless_lines(tmp_path, monkeypatch, capsys):
    """Other lines (warp installed but broken) are printed, and an import error still raises."""
    from l2r_jax.compat import MJX_WARP_MISSING, QuietImport

    (tmp_path / "l2r_noisy.py").write_text(
        f"print({MJX_WARP_MISSING[0]!r})\nprint('Failed to import warp: libcuda.so.1 not found')\n"
        f"print({MJX_WARP_MISSING[1]!r})\nimport os\nif os.environ.get('L2R_NOISY_FAIL'): raise ImportError('x')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(sys, "meta_path", [QuietImport("l2r_noisy", MJX_WARP_MISSING), *sys.meta_path])
    import l2r_noisy  # noqa: F401

    assert capsys.readouterr().out == "Failed to import warp: libcuda.so.1 not found\n"
    del sys.modules["l2r_noisy"]
    monkeypatch.setenv("L2R_NOISY_FAIL", "1")
    with pytest.raises(ImportError, match="x"):
        import l2r_noisy  # noqa: F401, F811
    assert capsys.readouterr().out == "Failed to import warp: libcuda.so.1 not found\n"
