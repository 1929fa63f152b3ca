"""Data parallelism on 4 CPU devices (``tests/test_parallel.py`` runs this file in a subprocess
with ``XLA_FLAGS=--xla_force_host_platform_device_count=4``; JAX fixes the device count at start)."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from jax.sharding import PartitionSpec as P

from l2r_jax.agents import ddpg, naf, offpolicy, parallel, ppo
from l2r_jax.agents.replay import Transition
from l2r_jax.envs.task import EnvConfig
from l2r_jax.training import config, logs, loop, run_folder

N = 4


def test_four_devices_are_visible():
    assert jax.device_count() == N and parallel.make_mesh(1) is None
    with pytest.raises(ValueError, match="num_devices=5, but 4 devices are visible"):
        parallel.make_mesh(5)


def test_the_optimizer_steps_on_the_mean_of_the_devices_gradients():
    mesh = parallel.make_mesh(N)
    opt = parallel.optimizer(optax.sgd(1.0), parallel.AXIS)
    grads = jnp.arange(N * 3, dtype=jnp.float32).reshape(N, 3)

    def step(g):
        updates, _ = opt.update(g[0], opt.init(jnp.zeros(3)))
        return updates[None]

    out = jax.jit(jax.shard_map(step, mesh=mesh, in_specs=P(parallel.AXIS), out_specs=P(parallel.AXIS)))(
        grads
    )
    np.testing.assert_allclose(out, -np.broadcast_to(grads.mean(0), (N, 3)))


def test_per_device_config_divides_batch_replay_and_learning_start():
    cfg = parallel.per_device(ddpg.PRESETS["ddpg"], N)
    assert (cfg.batch_size, cfg.replay_size, cfg.learning_starts) == (256, 250_000, 2_500)
    with pytest.raises(ValueError, match="algo.batch_size=100 must be a multiple of the 8 devices"):
        parallel.per_device(ddpg.PRESETS["ddpg_report"], 8)


def run_bandit(bandit, epochs, **changes):
    """DDPG on 4 devices, 16 envs (4 each), batches of 64 (16 each), as the single-device bandit test."""
    cfg = dataclasses.replace(
        ddpg.PRESETS["ddpg_report"],
        learning_starts=64,
        batch_size=64,
        ou_sigma=0.3,
        gamma=0.9,
        tau=0.05,
        **changes,
    )
    mesh = parallel.make_mesh(N)
    env, agent = bandit, ddpg.DDPG(cfg, 3, 2, axis_name=parallel.AXIS)
    state = offpolicy.init_stacked(cfg, env, agent, 16, jax.random.PRNGKey(0), mesh)
    epoch = offpolicy.make_epoch(cfg, env, agent, "raw41", 100, mesh)
    for _ in range(epochs):
        state, metrics = epoch(state)
    return cfg, agent, state, metrics


@pytest.fixture(scope="module")
def bandit_run(bandit):
    return run_bandit(bandit, 6)


def test_the_normalizer_sees_every_devices_observations(bandit):
    _, _, state, _ = run_bandit(bandit, 1, normalize_obs=True)
    count = np.asarray(state.normalizer.count)
    assert np.all(count == 16 * 100)
    np.testing.assert_array_equal(np.asarray(state.normalizer.mean), np.ones((N, 3)))


def test_each_device_holds_its_share_of_envs_buffer_and_steps(bandit_run):
    _, _, state, metrics = bandit_run
    assert state.ou.shape == (N, 4, 2) and state.buffer.data.obs.shape[:2] == (N, 100_000 // N)
    assert {d.id for d in state.ou.sharding.device_set} == {d.id for d in jax.devices()}
    assert np.all(np.asarray(state.env_steps) == 16 * 600)  # counted over all devices
    assert metrics["episodes"] == 16 * 100  # one-step episodes of all envs, summed over devices
    keys = np.asarray(
        jax.random.key_data(state.key) if jnp.issubdtype(state.key.dtype, jax.dtypes.prng_key) else state.key
    )
    assert len({tuple(k.ravel()) for k in keys}) == N  # each device explores with its own keys


def test_networks_and_normalizer_stay_identical_on_every_device(bandit_run):
    _, _, state, _ = bandit_run
    for tree in (state.agent, state.normalizer):
        for leaf in jax.tree.leaves(tree):
            leaf = np.asarray(leaf)
            np.testing.assert_array_equal(leaf, np.broadcast_to(leaf[:1], leaf.shape))


def test_the_data_parallel_loop_learns_the_bandit(bandit_run):
    cfg, agent, state, _ = bandit_run
    obs = offpolicy.normalized(cfg, parallel.replica(state.normalizer), jnp.ones((1, 3)))
    action = agent.policy(agent.policy_params(parallel.replica(state.agent)), obs)
    np.testing.assert_allclose(action, 0.7, atol=0.05)


def test_naf_averages_gradients_too():
    cfg = naf.PRESETS["naf_report"]
    mesh = parallel.make_mesh(N)
    agent = naf.NAF(cfg, 3, 2, axis_name=parallel.AXIS)
    state = jax.tree.map(lambda x: jnp.broadcast_to(x, (N, *jnp.shape(x))), agent.init(jax.random.PRNGKey(0)))
    k = jax.random.split(jax.random.PRNGKey(1), 2)
    batch = Transition(
        obs=jax.random.normal(k[0], (N, 8, 3)),
        action=jax.random.uniform(k[1], (N, 8, 2)),
        reward=jnp.ones((N, 8)),
        discount=jnp.full((N, 8), 0.9),
        next_obs=jnp.ones((N, 8, 3)),
    )

    def update(s, b):
        new, _ = agent.update(jax.tree.map(lambda x: x[0], s), jax.tree.map(lambda x: x[0], b), None)
        return jax.tree.map(lambda x: x[None], new)

    spec = P(parallel.AXIS)
    new = jax.jit(jax.shard_map(update, mesh=mesh, in_specs=(spec, spec), out_specs=spec))(state, batch)
    single = naf.NAF(cfg, 3, 2)  # one device, the same 32 transitions in one batch: the same step
    one_batch = jax.tree.map(lambda x: x.reshape(32, *x.shape[2:]), batch)
    whole, _ = jax.jit(single.update)(single.init(jax.random.PRNGKey(0)), one_batch, None)
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(a[0], b, rtol=2e-5, atol=1e-7), new.params, whole.params
    )


@pytest.fixture
def bandit_driver(monkeypatch):
    """The driver on bandits with RunEnv's 41 observations and 18 actions (no MJX to compile)."""
    from conftest import Bandit

    monkeypatch.setattr(loop, "_env", lambda cfg, auto_reset: Bandit(41, 18, auto_reset))


def driver_config(**changes):
    """DDPG on bandits with RunEnv's sizes: 8 envs, epochs of 5 steps (40 env steps), 3 epochs."""
    algo = dataclasses.replace(
        ddpg.PRESETS["ddpg_report"], learning_starts=16, batch_size=16, replay_size=1000, normalize_obs=True
    )
    return config.TrainConfig(
        **{
            **dict(
                algo=algo,
                env=EnvConfig(obs="raw41"),
                num_envs=8,
                steps_per_epoch=5,
                total_steps=120,
                checkpoint_every=40,
                eval_every=80,
                eval_envs=2,
                eval_episode_steps=(1,),
                progress=False,
            ),
            **changes,
        }
    )


TIMING = ("wall_s", "perf/env_steps_per_s")


def without(rows, eval_too=False):
    return [
        {k: v for k, v in r.items() if k not in TIMING and not (eval_too and k.startswith("eval/"))}
        for r in rows
    ]


def assert_same_policy(a, b):
    a, b = np.load(a / "policy.npz"), np.load(b / "policy.npz")
    for key in a.files:
        if key != "meta":
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.fixture
def whole_run(tmp_path, bandit_driver):
    """The uninterrupted 2-device run."""
    return loop.train(driver_config(run_dir=str(tmp_path / "whole"), num_devices=2))


def test_training_driver_on_two_devices_resumes_exactly_and_exports(tmp_path, bandit_driver, whole_run):
    part = loop.train(driver_config(run_dir=str(tmp_path / "part"), num_devices=2, total_steps=40))
    loop.train(driver_config(resume=str(part), num_devices=2))
    rows = logs.read_metrics(whole_run)
    assert [r["env_steps"] for r in rows] == [40, 80, 120] and rows[-1]["train/episodes"] == 40  # all 8 envs
    assert without(logs.read_metrics(part), eval_too=True) == without(rows, eval_too=True)  # part: eval at 40
    assert without(logs.read_metrics(part))[-1] == without(rows)[-1]
    assert_same_policy(part, whole_run)
    with pytest.raises(run_folder.RunDirError, match="devices"):
        loop.train(driver_config(resume=str(part), num_devices=1, total_steps=160))


def test_two_processes_of_two_devices_train_as_one_of_four(tmp_path, bandit_driver):
    """jax.distributed on localhost (gloo): the same run as one process with 4 devices, resumed too."""
    one = loop.train(driver_config(run_dir=str(tmp_path / "one"), num_devices=4))
    run_dir, script = tmp_path / "two", Path(__file__).parent / "multihost_train.py"
    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
        "PYTHONPATH": str(Path(__file__).resolve().parent.parent),
    }  # tests/: conftest's Bandit
    for total, resume in ((80, []), (120, ["resume"])):
        port = str(20000 + os.getpid() % 10000 + total)
        procs = [
            subprocess.Popen(
                [sys.executable, str(script), str(i), port, str(run_dir), str(total), *resume],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            for i in (0, 1)
        ]
        outs = [p.communicate(timeout=600)[0] for p in procs]
        assert all(p.returncode == 0 for p in procs), "\n".join(o[-3000:] for o in outs)
    assert json.loads((run_dir / "config.json").read_text())["devices"] == 4
    a, b = without(logs.read_metrics(run_dir), eval_too=True), without(logs.read_metrics(one), eval_too=True)
    assert [r["env_steps"] for r in a] == [40, 80, 120]
    for ra, rb in zip(a, b):  # gloo's reductions may order sums differently: float32 rounding
        assert ra.keys() == rb.keys() and all(np.isclose(ra[k], rb[k], rtol=1e-4, atol=1e-6) for k in ra), (
            ra,
            rb,
        )


def test_brax_ppo_pmaps_over_the_devices(bandit_driver, tmp_path):
    tiny = dataclasses.replace(
        ppo.PRESETS["ppo_report"], unroll_length=5, batch_size=4, num_minibatches=2, num_updates_per_batch=1
    )
    run = loop.train(
        config.TrainConfig(
            algo=tiny,
            env=EnvConfig(obs="raw41"),
            num_envs=4,
            total_steps=80,
            eval_envs=2,
            eval_episode_steps=(1,),
            progress=False,
            num_devices=2,
            run_dir=str(tmp_path / "ppo"),
        )
    )
    rows = logs.read_metrics(run)
    assert rows[-1]["env_steps"] == 80 and np.isfinite(rows[-1]["train/policy_loss"])
    assert json.loads((run / "config.json").read_text())["devices"] == 2
    with pytest.raises(ValueError, match="multiples of the 4 devices"):
        ppo.train_ppo(
            loop._env(None, True),
            None,
            dataclasses.replace(tiny, batch_size=2, num_minibatches=4),
            num_envs=2,
            total_steps=40,
        )
