"""Training: replay buffer, normalizer, DDPG's update, the driver's outputs, exact resume, train.py."""

import dataclasses
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from conftest import Bandit, run_files

from l2r_jax.agents import ddpg, normalizer, offpolicy, ppo, replay
from l2r_jax.compat import XLA_CPU_FLAGS
from l2r_jax.envs.task import EnvConfig
from l2r_jax.envs.wrappers import SurvivalShaping, survival_shaped
from l2r_jax.policy import load_policy, save_policy
from l2r_jax.training import checkpoints, cli, config, logs, loop, run_folder, system
from l2r_jax.training.interrupt import StopOnSignal

ROOT = Path(__file__).resolve().parent.parent

# A tiny run: 8 envs (conftest's batch), 5 steps per epoch (40 env steps), 400 env steps, checkpoints
# every 40, 20-step evaluations; the report's preset with layer norm and mirrored batches, so that both
# options run in the real loop. test_notebook trains at these settings: its programs come from the cache.
TINY = dict(
    num_envs=8,
    total_steps=400,
    steps_per_epoch=5,
    checkpoint_every=40,
    eval_every=200,
    eval_envs=2,
    eval_episode_steps=(20,),
    progress=False,
)
TINY_ALGO = dict(learning_starts=16, batch_size=16, replay_size=1000, layer_norm=True, mirror=True)


def tiny_config(run_dir, **overrides):
    algo = dataclasses.replace(ddpg.PRESETS["ddpg_report"], **TINY_ALGO)
    return config.TrainConfig(
        algo=algo, run_dir=None if run_dir is None else str(run_dir), **{**TINY, **overrides}
    )


_value = cli._override_value  # train.py's own: True -> true, (20,) -> [20]
TINY_CLI = [
    "algo=ddpg_report",
    *(f"algo.{k}={_value(v)}" for k, v in TINY_ALGO.items()),
    *(f"{k}={_value(v)}" for k, v in TINY.items()),
]


# -- replay buffer and normalizer --------------------------------------------------------------


def rows(values):
    v = jnp.asarray(values, jnp.float32)
    return replay.Transition(obs=v[:, None], action=v[:, None], reward=v, discount=v, next_obs=v[:, None])


def test_replay_buffer_is_a_ring_that_overwrites_the_oldest():
    buf = replay.init(5, rows([0.0]))
    buf = replay.insert(buf, rows([1, 2, 3]))
    assert int(buf.size) == 3 and int(buf.position) == 3
    buf = replay.insert(buf, rows([4, 5, 6]))
    assert int(buf.size) == 5 and int(buf.position) == 1
    np.testing.assert_array_equal(buf.data.reward, [6, 2, 3, 4, 5])


def test_replay_samples_only_filled_rows():
    buf = replay.insert(replay.init(100, rows([0.0])), rows([7, 8]))
    batch = replay.sample(buf, jax.random.PRNGKey(0), 256)
    assert set(np.asarray(batch.reward).tolist()) == {7.0, 8.0}


def test_replay_refuses_a_batch_larger_than_the_buffer():
    with pytest.raises(ValueError, match="does not fit"):
        replay.insert(replay.init(2, rows([0.0])), rows([1, 2, 3]))


def test_normalizer_equals_numpy_mean_and_std_over_all_batches():
    x = np.random.default_rng(0).normal(3.0, 2.0, (300, 4)).astype(np.float32)
    norm = normalizer.init(4)
    for part in np.split(x, [10, 110, 250]):
        norm = normalizer.update(norm, jnp.asarray(part))
    np.testing.assert_allclose(norm.mean, x.mean(0), rtol=1e-5)
    np.testing.assert_allclose(norm.std, x.std(0), rtol=1e-4)
    np.testing.assert_allclose(normalizer.apply(norm, x), (x - x.mean(0)) / x.std(0), atol=1e-4)


# -- DDPG's update -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small_ddpg():
    agent = ddpg.DDPG(dataclasses.replace(ddpg.PRESETS["ddpg_report"], tau=0.5), obs_size=3, action_size=2)
    return agent, agent.init(jax.random.PRNGKey(0))


def test_critic_loss_is_the_mean_squared_bellman_error(small_ddpg):
    agent, state = small_ddpg
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    batch = replay.Transition(
        obs=jax.random.normal(k[0], (5, 3)),
        action=jax.random.uniform(k[1], (5, 2)),
        reward=jnp.arange(5.0),
        discount=jnp.array([0.99, 0.99, 0.0, 0.99, 0.5]),
        next_obs=jax.random.normal(k[2], (5, 3)),
    )
    q_next = agent.critic.apply(
        state.target_critic, batch.next_obs, agent.actor.apply(state.target_actor, batch.next_obs)
    )
    q = agent.critic.apply(state.critic, batch.obs, batch.action)
    expected = np.mean(
        (np.asarray(q) - (np.arange(5.0) + np.asarray(batch.discount) * np.asarray(q_next))) ** 2
    )
    loss, _ = agent.critic_loss(state.critic, state, batch)
    np.testing.assert_allclose(loss, expected, rtol=1e-5)


def test_twin_critics_both_regress_on_the_smaller_target_value():
    """Clipped double-Q: y = r + discount * min(Q_target_1, Q_target_2); loss = MSE_1 + MSE_2; actor ascends Q_1."""
    agent = ddpg.DDPG(
        dataclasses.replace(ddpg.PRESETS["ddpg_report"], twin_critics=True), obs_size=3, action_size=2
    )
    state = agent.init(jax.random.PRNGKey(0))
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    batch = replay.Transition(
        obs=jax.random.normal(k[0], (5, 3)),
        action=jax.random.uniform(k[1], (5, 2)),
        reward=jnp.arange(5.0),
        discount=jnp.array([0.99, 0.99, 0.0, 0.99, 0.5]),
        next_obs=jax.random.normal(k[2], (5, 3)),
    )
    critic_i = lambda params, i: jax.tree.map(lambda x: x[i], params)
    next_action = agent.actor.apply(state.target_actor, batch.next_obs)
    next_q = [
        np.asarray(agent.critic.apply(critic_i(state.target_critic, i), batch.next_obs, next_action))
        for i in (0, 1)
    ]
    assert np.abs(next_q[0] - next_q[1]).min() > 1e-4  # two differently initialized critics
    target = np.arange(5.0) + np.asarray(batch.discount) * np.minimum(*next_q)
    q = [np.asarray(agent.critic.apply(critic_i(state.critic, i), batch.obs, batch.action)) for i in (0, 1)]
    loss, q_first = agent.critic_loss(state.critic, state, batch)
    np.testing.assert_allclose(loss, np.mean((q[0] - target) ** 2) + np.mean((q[1] - target) ** 2), rtol=1e-5)
    np.testing.assert_allclose(q_first, q[0], rtol=1e-6)
    actor_q1 = agent.critic.apply(
        critic_i(state.critic, 0), batch.obs, agent.actor.apply(state.actor, batch.obs)
    )
    np.testing.assert_allclose(
        agent.actor_loss(state.actor, state.critic, batch.obs), -np.mean(actor_q1), rtol=1e-6
    )


def test_targets_move_by_tau_towards_the_online_networks(small_ddpg):
    agent, state = small_ddpg
    batch = replay.Transition(
        obs=jnp.ones((4, 3)),
        action=jnp.full((4, 2), 0.5),
        reward=jnp.ones(4),
        discount=jnp.full(4, 0.9),
        next_obs=jnp.ones((4, 3)),
    )
    new, metrics = agent.update(state, batch, jax.random.PRNGKey(0))
    assert set(metrics) == {"train/critic_loss", "train/actor_loss", "train/q"}
    expected = jax.tree.map(lambda t, o: 0.5 * t + 0.5 * o, state.target_actor, new.actor)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6), new.target_actor, expected)


def test_ddpg_learns_the_best_action_of_a_bandit(bandit):
    """The whole loop (acting, noise, buffer, updates) on a problem with a known answer."""
    cfg = dataclasses.replace(
        ddpg.PRESETS["ddpg_report"], learning_starts=64, batch_size=64, ou_sigma=0.3, gamma=0.9, tau=0.05
    )
    env, agent = bandit, ddpg.DDPG(cfg, 3, 2)
    state = offpolicy.init(cfg, env, agent, 16, jax.random.PRNGKey(0))
    epoch = offpolicy.make_epoch(cfg, env, agent, "raw41", 100)
    for _ in range(6):
        state, metrics = epoch(state)
    action = agent.policy(agent.policy_params(state.agent), jnp.ones((1, 3)))
    np.testing.assert_allclose(action, 0.7, atol=0.05)
    assert metrics["episodes"] == 16 * 100


def test_the_loop_trains_two_critics_with_twin_critics(bandit):
    cfg = dataclasses.replace(ddpg.PRESETS["ddpg_report"], learning_starts=8, batch_size=8, twin_critics=True)
    env, agent = bandit, ddpg.DDPG(cfg, 3, 2)
    kernel = lambda s: np.asarray(s.agent.critic["params"]["mlp"]["dense_0"]["kernel"])
    state = offpolicy.init(cfg, env, agent, 4, jax.random.PRNGKey(0))
    start = kernel(state)  # the epoch donates its input state
    state, metrics = offpolicy.make_epoch(cfg, env, agent, "raw41", 10)(state)
    assert kernel(state).shape == (2, 5, 64)  # [critic, obs + action, hidden]
    assert not np.allclose(kernel(state)[0], kernel(state)[1])
    assert np.all(np.abs(kernel(state) - start).reshape(2, -1).max(axis=1) > 0)  # both updated
    assert np.isfinite(float(metrics["train/critic_loss"])) and np.isfinite(float(metrics["train/q"]))


class SurvivingBandit(Bandit):
    """The bandit whose one-step episodes end at the step limit (truncation), not in a fall."""

    def step(self, state, action):
        nxt = super().step(state, action)
        return nxt.replace(info={**nxt.info, "truncation": jnp.ones(())})


@pytest.mark.parametrize(
    "env, shaping", [(SurvivingBandit(), 0.02), (Bandit(), -0.5)], ids=["survived", "fell"]
)
def test_the_loop_learns_from_the_shaped_reward_and_logs_the_graded_distance(env, shaping):
    """``algo.alive_bonus`` (0.02 m per step survived) and ``algo.fall_penalty`` (0.5 m per fall)
    enter the replay buffer's rewards, scaled; the training episodes' distance stays the graded one."""
    cfg = dataclasses.replace(
        ddpg.PRESETS["ddpg_report"],
        learning_starts=10**6,
        reward_scale=10.0,
        alive_bonus=0.02,
        fall_penalty=0.5,
    )
    env, agent = survival_shaped(env, cfg.alive_bonus, cfg.fall_penalty), ddpg.DDPG(cfg, 3, 2)
    state = offpolicy.init(cfg, env, agent, 4, jax.random.PRNGKey(0))
    state, metrics = offpolicy.make_epoch(cfg, env, agent, "raw41", 5)(state)
    buffer = state.buffer.data
    graded = -np.sum((np.asarray(buffer.action[:20]) - 0.7) ** 2, axis=1)  # the bandit's reward (m)
    np.testing.assert_allclose(buffer.reward[:20], 10.0 * (graded + shaping), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(metrics["episode_distance_sum"], graded.sum(), rtol=1e-5)


def test_the_driver_trains_ddpg_on_the_shaped_env(tmp_path, monkeypatch):
    """``train.py algo.alive_bonus=...``: the loop steps ``SurvivalShaping`` over the run's env."""
    seen = {}

    def make_epoch(cfg, env, *args, **kwargs):
        seen["env"] = env
        raise RuntimeError("stop before compiling")

    monkeypatch.setattr(offpolicy, "make_epoch", make_epoch)
    cfg = tiny_config(tmp_path / "run")
    with pytest.raises(RuntimeError, match="stop before compiling"):
        loop.train(dataclasses.replace(cfg, algo=dataclasses.replace(cfg.algo, alive_bonus=0.02)))
    assert isinstance(seen["env"], SurvivalShaping) and seen["env"].alive_bonus == 0.02


def test_parameter_noise_perturbs_the_acting_policy_and_adapts_its_std(bandit):
    cfg = dataclasses.replace(
        ddpg.PRESETS["ddpg_report"],
        learning_starts=10**6,
        param_noise_std=0.05,
        param_noise_interval=2,
        ou_sigma=0.0,
    )
    env, agent = bandit, ddpg.DDPG(cfg, 3, 2)
    state = offpolicy.init(cfg, env, agent, 4, jax.random.PRNGKey(0))
    state, metrics = offpolicy.make_epoch(cfg, env, agent, "raw41", 10)(state)
    params, acting = agent.policy_params(state.agent), state.behaviour_params
    gap = agent.policy(params, jnp.ones((1, 3))) - agent.policy(acting, jnp.ones((1, 3)))
    assert float(jnp.abs(gap).max()) > 0
    assert float(state.param_noise_std) != 0.05  # adapted 5 times (every 2 steps), by 1.01 each


def test_ou_sigma_spread_runs_env_0_noiseless_and_the_last_env_at_full_noise(bandit):
    """``algo.ou_sigma_spread``: env i of n acts with OU sigma ``ou_sigma * i / (n - 1)``."""
    cfg = dataclasses.replace(
        ddpg.PRESETS["ddpg_report"], learning_starts=10**6, ou_sigma=0.2, ou_sigma_spread=True
    )
    np.testing.assert_allclose(offpolicy.ou_sigma(cfg, 5)[:, 0], [0.0, 0.05, 0.1, 0.15, 0.2])
    assert float(offpolicy.ou_sigma(cfg, 1)) == pytest.approx(0.2)  # one env: full noise
    assert float(offpolicy.ou_sigma(dataclasses.replace(cfg, ou_sigma_spread=False), 5)) == pytest.approx(0.2)
    env, agent = bandit, ddpg.DDPG(cfg, 3, 2)
    state = offpolicy.init(cfg, env, agent, 8, jax.random.PRNGKey(0))
    greedy = np.asarray(agent.policy(agent.policy_params(state.agent), jnp.ones((1, 3))))[0]
    state, _ = offpolicy.make_epoch(cfg, env, agent, "raw41", 3)(state)
    noise = np.asarray(state.buffer.data.action[:24]).reshape(3, 8, 2) - greedy  # [step, env, action]
    assert np.all(noise[:, 0] == 0) and np.all(np.abs(noise[:, -1]) > 1e-4)


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="algo.batch_size"):
        dataclasses.replace(ddpg.PRESETS["ddpg"], batch_size=0)
    with pytest.raises(ValueError, match="env.obs must be one of"):
        EnvConfig(obs="raw42")


# -- the driver -----------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory, compile_cache):
    run_dir = tmp_path_factory.mktemp("runs") / "tiny"
    return loop.train(tiny_config(run_dir))


def test_a_run_writes_metrics_checkpoints_policy_and_curve(tiny_run):
    names = {p.name for p in tiny_run.iterdir()}
    assert {
        "config.json",
        "metrics.csv",
        "policy.npz",
        "policy_best.npz",
        "learning_curve.png",
        "checkpoints",
        "tb",
    } <= names
    metrics = logs.read_metrics(tiny_run)
    assert [r["env_steps"] for r in metrics] == list(range(40, 401, 40))
    assert {"wall_s", "perf/env_steps_per_s", "train/critic_loss", "train/actor_loss"} <= set(metrics[-1])
    assert [r["env_steps"] for r in metrics if "eval/distance_m_20" in r] == [200, 400]
    assert sorted(int(p.name) for p in (tiny_run / "checkpoints").iterdir()) == [320, 360, 400]  # 3 kept
    assert any((tiny_run / "tb").iterdir())


def test_resuming_a_finished_run_says_so_and_changes_nothing(tiny_run, tmp_path):
    run_dir = Path(shutil.copytree(tiny_run, tmp_path / "run"))
    before = {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()}
    out = subprocess.run(
        [sys.executable, "train.py", f"resume={run_dir}", "total_steps=400"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    assert "already at 400 env steps (total_steps=400); nothing changed" in out.stderr
    assert {p: p.read_bytes() for p in run_dir.rglob("*") if p.is_file()} == before


def system_records(run_dir):
    return [json.loads(line) for line in (run_dir / "system.jsonl").read_text().splitlines()]


def test_a_run_records_the_stack_and_machine_it_ran_on(tiny_run):
    [record] = system_records(tiny_run)
    assert record["env_steps"] == 0 and record["backend"] == jax.default_backend()
    assert record["packages"]["jax"] == jax.__version__ and record["packages"]["mujoco"] == mujoco.__version__
    assert record["devices"] == [d.device_kind for d in jax.devices()] and record["cpu"] == system.cpu_model()
    assert record["avx512"] in (True, False) and all(f in record["xla_flags"] for f in XLA_CPU_FLAGS)


def test_exported_policy_runs_in_numpy_like_the_actor(tiny_run):
    import orbax.checkpoint as ocp

    policy = load_policy(tiny_run / "policy.npz", obs_layout="transformed57")
    assert policy.algo == "ddpg" and policy.env["difficulty"] == 0 and policy.info["env_steps"] == 400
    cfg = tiny_config(tiny_run)
    env = loop._env(cfg, auto_reset=True)
    agent = ddpg.DDPG(cfg.algo, env.observation_size, env.action_size)
    with ocp.CheckpointManager((tiny_run / "checkpoints").absolute()) as manager:
        template = jax.eval_shape(
            lambda: {
                "state": offpolicy.init(cfg.algo, env, agent, cfg.num_envs, jax.random.PRNGKey(0)),
                "wall_s": jnp.zeros(()),
            }
        )
        restored = checkpoints.unpack(
            manager.restore(400, args=ocp.args.StandardRestore(checkpoints.pack(template))), template
        )
    obs = np.random.default_rng(0).normal(size=(6, 57)).astype(np.float32)
    expected = agent.policy(agent.policy_params(restored["state"].agent), jnp.asarray(obs))
    np.testing.assert_allclose(policy(obs), expected, atol=1e-5)


def test_policy_best_is_the_policy_of_the_best_evaluation(tiny_run):
    evals = [r for r in logs.read_metrics(tiny_run) if "eval/distance_m_20" in r]
    best = max(
        evals, key=lambda r: r["eval/distance_m_20"]
    )  # the first of equals: only a better one replaces it
    policy = load_policy(tiny_run / "policy_best.npz", obs_layout="transformed57")
    assert (
        policy.info["env_steps"] == best["env_steps"] and policy.info["selected_by"] == "eval/distance_m_20"
    )
    assert policy.info["eval/distance_m_20"] == pytest.approx(best["eval/distance_m_20"], rel=1e-5)


def test_the_best_policy_is_replaced_only_by_a_better_evaluation_also_after_a_resume(tmp_path):
    cfg = tiny_config(tmp_path, eval_every=10, checkpoint_every=10**6)
    written = []

    def export(path, info):
        written.append(info["env_steps"])
        save_policy(
            path,
            [(np.zeros((57, 18)), np.zeros(18))],
            algo="ddpg",
            obs_layout="transformed57",
            activation="relu",
            output="sigmoid",
            env={},
            info=info,
        )

    def epochs(resume_step):
        manager, _ = checkpoints.open_manager(cfg, tmp_path)
        log = logs.RunLog(tmp_path, ["perf/env_steps_per_s", "eval/distance_m_20"], resume_step)
        return loop._Epochs(
            cfg,
            log,
            manager,
            evaluate=lambda d: {"eval/distance_m_20": d},
            steps=resume_step or 0,
            total=100,
            wall0=0.0,
            best_path=tmp_path / loop.BEST_POLICY,
        )

    for resume_step, distances in ((None, {10: 1.0, 20: 3.0, 30: 2.0}), (30, {40: 3.0, 50: 3.5})):
        run = epochs(resume_step)
        try:
            for steps, d in distances.items():
                run.after(steps, {"perf/env_steps_per_s": 1.0}, d, lambda: {"x": jnp.ones(2)}, export)
        finally:
            run.close()
    assert written == [10, 20, 50]
    assert load_policy(tmp_path / loop.BEST_POLICY).info == {
        "env_steps": 50,
        "selected_by": "eval/distance_m_20",
        "eval/distance_m_20": 3.5,
    }


def test_a_non_finite_loss_stops_the_run_before_its_checkpoint(tmp_path):
    cfg = tiny_config(tmp_path, checkpoint_every=10, eval_every=10**6)
    manager, _ = checkpoints.open_manager(cfg, tmp_path)
    log = logs.RunLog(tmp_path, ["perf/env_steps_per_s", "train/critic_loss"], None)
    epochs = loop._Epochs(cfg, log, manager, evaluate=None, steps=0, total=100, wall0=0.0)
    try:
        assert not epochs.after(
            10, {"perf/env_steps_per_s": 1.0, "train/critic_loss": 0.5}, None, lambda: {"x": jnp.ones(2)}
        )
        with pytest.raises(
            loop.TrainingDiverged, match="at 20 env steps: train/critic_loss not finite.*at 10"
        ):
            epochs.after(
                20,
                {"perf/env_steps_per_s": 1.0, "train/critic_loss": float("nan")},
                None,
                lambda: {"x": jnp.ones(2)},
            )
        assert manager.all_steps() == [10]
    finally:
        epochs.close()
    assert [r["env_steps"] for r in logs.read_metrics(tmp_path)] == [10, 20]


def test_a_run_out_of_time_ends_after_that_epoch_with_an_evaluation_and_a_checkpoint(tmp_path):
    cfg = tiny_config(tmp_path, max_minutes=0.0)
    manager, _ = checkpoints.open_manager(cfg, tmp_path)
    log = logs.RunLog(tmp_path, ["perf/env_steps_per_s", "eval/x"], None)
    epochs = loop._Epochs(
        cfg, log, manager, evaluate=lambda params: {"eval/x": params}, steps=0, total=400, wall0=0.0
    )
    try:
        assert epochs.after(40, {"perf/env_steps_per_s": 1.0}, 2.5, lambda: {"x": jnp.ones(2)})  # over
        assert manager.all_steps() == [40]
    finally:
        epochs.close()
    assert logs.read_metrics(tmp_path) == [
        {"env_steps": 40, "wall_s": pytest.approx(0, abs=1), "perf/env_steps_per_s": 1.0, "eval/x": 2.5}
    ]


def test_a_stop_asked_for_by_a_signal_ends_the_run_after_that_epoch_with_an_evaluation_and_a_checkpoint(
    tmp_path,
):
    cfg = tiny_config(tmp_path)
    manager, _ = checkpoints.open_manager(cfg, tmp_path)
    log = logs.RunLog(tmp_path, ["perf/env_steps_per_s", "eval/x"], None)
    stop = StopOnSignal(enabled=False)
    epochs = loop._Epochs(
        cfg,
        log,
        manager,
        evaluate=lambda params: {"eval/x": params},
        steps=0,
        total=400,
        wall0=0.0,
        stop=stop,
    )
    try:
        assert not epochs.after(40, {"perf/env_steps_per_s": 1.0}, 2.5, lambda: {"x": jnp.ones(2)})
        stop.signum = signal.SIGTERM
        assert epochs.after(80, {"perf/env_steps_per_s": 1.0}, 3.5, lambda: {"x": jnp.ones(2)})  # over
        assert manager.all_steps() == [40, 80]
    finally:
        epochs.close()
    assert [r.get("eval/x") for r in logs.read_metrics(tmp_path)] == [None, 3.5]


def test_a_run_also_evaluates_where_it_first_reaches_each_eval_at_step(tmp_path):
    """``eval_at`` adds evaluations to ``eval_every``'s: at the first epoch that reaches each step."""
    cfg = tiny_config(tmp_path, eval_every=50, eval_at=(25, 30, 72), checkpoint_every=10**6)
    manager, _ = checkpoints.open_manager(cfg, tmp_path)
    log = logs.RunLog(tmp_path, ["perf/env_steps_per_s", "eval/x"], None)
    epochs = loop._Epochs(
        cfg, log, manager, evaluate=lambda params: {"eval/x": params}, steps=0, total=100, wall0=0.0
    )
    try:
        for steps in range(10, 101, 10):
            epochs.after(steps, {"perf/env_steps_per_s": 1.0}, float(steps), lambda: {"x": jnp.ones(2)})
    finally:
        epochs.close()
    assert [r["env_steps"] for r in logs.read_metrics(tmp_path) if "eval/x" in r] == [30, 50, 80, 100]


@pytest.mark.parametrize(
    "start, eval_at, expected",
    [
        (0, (), 200),  # eval_every=200 (checkpoint_every=400)
        (0, (500_000,), 200),  # beyond total_steps: no effect
        (0, (50, 150, 400), 50),  # the first gap, from the start
        (100, (50, 150, 400), 50),  # 100 -> 150 (50 is behind)
        (150, (50, 150, 170, 400), 20),  # 170 -> 400's gap is longer than 150 -> 170
    ],
)
def test_ppo_epochs_are_no_longer_than_the_gaps_to_the_eval_at_steps_ahead(start, eval_at, expected):
    cfg = tiny_config(None, total_steps=400, checkpoint_every=400, eval_every=200, eval_at=eval_at)
    assert loop._epoch_steps(cfg, start) == expected


@pytest.mark.parametrize(
    "num_envs, batch_size, num_minibatches, epochs, planned",
    [
        (4096, 256, 16, 16, 8_273_920),  # the preset: 96 updates of 81,920, 16 epochs of 6
        (
            4096,
            512,
            32,
            12,
            8_273_920,
        ),  # Playground's 512 x 32: 24 updates of 327,680, 12 epochs of 2 (16 of 2 run 32)
        (256, 64, 4, 16, 8_053_760),  # run J's: 1,558 updates of 5,120, 16 epochs of 98
    ],
)
def test_ppo_epochs_reach_each_budget_without_running_whole_epochs_past_the_total(
    num_envs, batch_size, num_minibatches, epochs, planned
):
    """8M env steps evaluated at the report's budgets (eval_at; epochs of at most 0.5M)."""
    algo = dataclasses.replace(ppo.PRESETS["ppo"], batch_size=batch_size, num_minibatches=num_minibatches)
    cfg = config.TrainConfig(
        algo=algo,
        num_envs=num_envs,
        total_steps=8_000_000,
        eval_every=8_000_000,
        checkpoint_every=8_000_000,
        eval_at=(500_000, 1_000_000, 2_000_000, 4_000_000),
    )
    warmup = algo.warmup_steps(num_envs)
    assert loop._ppo_epochs(cfg, 0, cfg.total_steps, warmup) == epochs
    assert algo.planned_steps(cfg.total_steps, epochs, warmup) == planned


def test_an_existing_run_dir_is_never_overwritten(tiny_run):
    with pytest.raises(run_folder.RunDirError, match="resume="):
        loop.train(tiny_config(tiny_run))


def test_resume_refuses_changed_settings_and_names_both_values(tiny_run):
    cfg = tiny_config(None, resume=str(tiny_run), num_envs=4, env=EnvConfig(obs="raw41"))
    with pytest.raises(
        run_folder.RunDirError,
        match=r"env, num_envs differ .*env.obs: 'transformed57' in the run, "
        r"'raw41' given; num_envs: 8 in the run, 4 given",
    ):
        loop.train(cfg)


def test_evaluation_noise_is_a_setting_of_the_run_that_a_resume_keeps(tiny_run):
    assert config.saved_config(tiny_run)["eval_action_noise"] == 0.0
    with pytest.raises(run_folder.RunDirError, match=r"eval_action_noise: 0.0 in the run, 0.01 given"):
        loop.train(tiny_config(None, resume=str(tiny_run), eval_action_noise=0.01))


def test_randomized_strengths_are_a_setting_of_the_run_that_a_resume_keeps(tiny_run):
    assert config.saved_config(tiny_run)["muscle_strength_sd"] == 0.0
    with pytest.raises(run_folder.RunDirError, match=r"muscle_strength_sd: 0.0 in the run, 0.1 given"):
        loop.train(tiny_config(None, resume=str(tiny_run), muscle_strength_sd=0.1))


@pytest.mark.parametrize(
    "preset, setting, value, message",
    [
        ("ddpg", "alive_bonus", float("nan"), "algo.alive_bonus must be finite, got nan"),
        ("ddpg", "actor_lr", 0.0, r"algo.actor_lr must be a number in \(0, 1\]"),
        ("ddpg", "ou_theta", 1.5, r"algo.ou_theta must be a number in \[0, 1\]"),
        ("naf", "reward_scale", -1.0, r"algo.reward_scale must be a number in \(0, 1e6\]"),
        ("naf", "ou_mu", float("inf"), "algo.ou_mu must be finite, got inf"),
        ("ppo", "fall_penalty", float("nan"), "algo.fall_penalty must be finite"),
        ("ppo", "learning_rate", float("inf"), "algo.learning_rate must be finite"),
    ],
)
def test_algorithm_settings_refuse_non_finite_and_out_of_range_values_naming_them(
    preset, setting, value, message
):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(cli.PRESETS[preset], **{setting: value})


@pytest.mark.parametrize(
    "setting, value, message",
    [
        ("eval_action_noise", -0.01, r"eval_action_noise must be a number in \[0, 1\]"),
        ("eval_action_noise", float("nan"), "eval_action_noise must be finite"),
        ("eval_action_noise", float("inf"), "eval_action_noise must be finite"),
        ("max_minutes", -1.0, r"max_minutes must be a number in \[0, inf\)"),
        ("eval_at", (500, 0), r"eval_at \(each entry\) must be an int in \[1, inf\), got \(500, 0\)"),
        ("max_minutes", float("nan"), "max_minutes must be finite"),
        ("muscle_strength_sd", 0.6, r"muscle_strength_sd must be a number in \[0, 0.5\]"),
        ("muscle_strength_sd", float("nan"), "muscle_strength_sd must be finite"),
    ],
)
def test_training_settings_refuse_non_finite_and_negative_values_naming_them(setting, value, message):
    with pytest.raises(ValueError, match=message):
        tiny_config(None, **{setting: value})


def test_the_run_s_evaluation_adds_its_evaluation_noise():
    """``eval_action_noise`` reaches the episodes: on the bandit (one-step episodes, progress
    -sum((a - 0.7)^2)) a constant policy's evaluation falls by about 2 * sd^2 with noise."""
    half = lambda params, obs: jnp.full(obs.shape[:-1] + (2,), 0.5)
    metrics = {
        sd: loop._make_evaluate(
            tiny_config(None, eval_envs=1024, eval_episode_steps=(1,), eval_action_noise=sd),
            Bandit(auto_reset=False),
            half,
        )(None)
        for sd in (0.0, 0.1)
    }
    assert float(metrics[0.0]["eval/distance_m_1"]) == pytest.approx(-0.08, rel=1e-5)
    assert float(metrics[0.1]["eval/distance_m_1"]) == pytest.approx(-0.1, abs=0.01)


def test_resume_refuses_a_time_limit_the_run_has_used_up(tiny_run):
    """``max_minutes`` counts the run's whole training time, resumes included: a resume with none
    left would stop after one epoch, so it is refused, and nothing in the run changes."""
    before = run_files(tiny_run)
    cfg = tiny_config(None, resume=str(tiny_run), total_steps=800, max_minutes=1e-6)
    with pytest.raises(
        run_folder.RunDirError,
        match=r"has trained \d+\.\d minutes, and max_minutes=1e-06 counts its "
        r"whole training time, resumes included; pass a larger",
    ):
        loop.train(cfg)
    assert run_files(tiny_run) == before


def test_resume_on_the_command_line_continues_with_the_run_s_own_settings(tmp_path):
    started = cli.compose(
        [
            "algo=naf",
            "algo.tau=0.01",
            "algo.l_hidden=[8,8]",
            "num_envs=8",
            "env.obs=raw41",
            "env.difficulty=2",
            "eval_episode_steps=[500,1000]",
            "max_minutes=7.5",
            f"run_dir={tmp_path}",
        ]
    )
    run_folder._prepare_run_dir(started, "naf")  # writes config.json
    (tmp_path / "checkpoints" / "40").mkdir(parents=True)  # a checkpoint to resume from

    resumed = cli.compose([f"resume={tmp_path}", "total_steps=50000"])
    assert resumed == dataclasses.replace(started, run_dir=None, resume=str(tmp_path), total_steps=50000)
    assert run_folder._prepare_run_dir(resumed, "naf") == tmp_path
    for changed, name in (("num_envs=16", "num_envs"), ("algo=naf_report", "algo"), ("algo.tau=0.5", "algo")):
        with pytest.raises(run_folder.RunDirError, match=f"{name} differ"):
            run_folder._prepare_run_dir(cli.compose([f"resume={tmp_path}", changed]), "naf")


def test_deleting_resume_on_the_command_line_takes_no_run_settings(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"num_envs": 8}))
    assert cli.with_run_settings([f"~resume={tmp_path}", "seed=1"]) == [f"~resume={tmp_path}", "seed=1"]
    assert cli.with_run_settings([f"+resume={tmp_path}"]) == [  # with saved_config's defaults of older runs
        "network_precision='default'",
        "eval_action_noise=0.0",
        "muscle_strength_sd=0.0",
        "num_envs=8",
        "env.physics_precision='default'",
        "env.physics='mujoco'",
        f"+resume={tmp_path}",
    ]


def test_resume_refuses_a_run_whose_algorithm_settings_match_no_algorithm(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"algo": {"gamma": 0.99, "foo": 1}}))
    with pytest.raises(ValueError, match="match no algorithm"):
        cli.with_run_settings([f"resume={tmp_path}"])


def old_run(run_dir):
    """The run folder of a run from before the precision settings: JAX's default precision."""
    saved = config.jsonable(tiny_config(run_dir))
    del saved["network_precision"], saved["env"]["physics_precision"]
    (run_dir / "config.json").write_text(json.dumps(saved))
    (run_dir / "checkpoints" / "40").mkdir(parents=True)
    return run_dir


def test_runs_from_before_the_precision_settings_resume_with_jax_s_default_precision(tmp_path):
    run = str(old_run(tmp_path))
    old = tiny_config(
        None,
        resume=run,
        network_precision="default",
        env=EnvConfig(obs=config.TRAIN_OBS, physics_precision="default"),
    )
    assert run_folder._prepare_run_dir(old, "ddpg") == tmp_path
    with pytest.raises(
        run_folder.RunDirError,
        match="env, network_precision differ .*env.physics_precision: 'default' in the run, 'float32' given",
    ):
        run_folder._prepare_run_dir(tiny_config(None, resume=run), "ddpg")


def test_runs_from_before_the_precision_settings_resume_on_the_command_line_as_they_ran(tmp_path):
    resumed = cli.compose([f"resume={old_run(tmp_path)}"])
    assert (resumed.network_precision, resumed.env.physics_precision) == ("default", "default")
    assert run_folder._prepare_run_dir(resumed, "ddpg") == tmp_path


def test_ddpg_runs_from_before_the_survival_and_noise_spread_settings_resume_as_they_ran(tmp_path):
    saved = config.jsonable(tiny_config(tmp_path))
    for name in config.OFFPOLICY_ADDED:
        del saved["algo"][name]
    (tmp_path / "config.json").write_text(json.dumps(saved))
    (tmp_path / "checkpoints" / "40").mkdir(parents=True)
    resumed = cli.compose([f"resume={tmp_path}"])
    assert (resumed.algo.alive_bonus, resumed.algo.fall_penalty, resumed.algo.ou_sigma_spread) == (
        0.0,
        0.0,
        False,
    )
    assert run_folder._prepare_run_dir(resumed, "ddpg") == tmp_path


def test_ppo_runs_from_before_the_learning_rate_schedule_resume_as_they_ran(tmp_path):
    saved = config.jsonable(
        config.TrainConfig(**{**TINY, "num_envs": 4096}, algo=ppo.PRESETS["ppo"], run_dir=str(tmp_path))
    )
    for name in config.PPO_ADDED:
        del saved["algo"][name]
    (tmp_path / "config.json").write_text(json.dumps(saved))
    (tmp_path / "checkpoints" / "40").mkdir(parents=True)
    resumed = cli.compose([f"resume={tmp_path}"])
    assert resumed.algo == ppo.PRESETS["ppo"] and resumed.algo.learning_rate_schedule == "none"
    assert run_folder._prepare_run_dir(resumed, "ppo") == tmp_path


@pytest.mark.parametrize("precision, jax_setting", [("float32", "float32"), ("default", None)])
def test_the_networks_are_traced_at_network_precision(tmp_path, monkeypatch, precision, jax_setting):
    seen = []
    monkeypatch.setattr(
        loop,
        "_train_offpolicy",
        lambda cfg, run_dir, stop: seen.append(jax.config.jax_default_matmul_precision) or 0,
    )
    monkeypatch.setattr(logs, "plot_learning_curve", lambda run_dir: None)
    loop.train(tiny_config(tmp_path, network_precision=precision))
    assert seen == [jax_setting]
    with pytest.raises(ValueError, match="network_precision must be one of"):
        tiny_config(tmp_path, network_precision="tf32")


def test_resume_after_a_kill_gives_the_same_run(tiny_run, tmp_path, cache_env):
    """Kill train.py (SIGKILL) after its checkpoint at 80 steps, resume with ``train.py resume=DIR``:
    the metrics and the policy equal those of the run that was never interrupted, bit for bit."""
    run_dir = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "train.py", *TINY_CLI, f"run_dir={run_dir}"],
        cwd=ROOT,
        env=cache_env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 600
    while not (run_dir / "checkpoints" / "80").is_dir():
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert time.time() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (run_dir / "policy.npz").exists()  # it died mid-run

    out = subprocess.run(
        [sys.executable, "train.py", f"resume={run_dir}"],
        cwd=ROOT,
        env=cache_env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    killed, resumed = system_records(run_dir)  # a line per start, at the env step it starts from
    assert killed["env_steps"] == 0 and resumed["env_steps"] >= 80 and resumed["env_steps"] % 40 == 0
    strip = lambda rows: [
        {k: v for k, v in r.items() if k not in ("wall_s", "perf/env_steps_per_s")} for r in rows
    ]
    assert strip(logs.read_metrics(run_dir)) == strip(logs.read_metrics(tiny_run))
    for name in ("policy.npz", "policy_best.npz"):
        a, b = np.load(run_dir / name), np.load(tiny_run / name)
        for key in a.files:
            if key != "meta":
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name}: {key}")


def test_sigterm_stops_train_py_after_a_checkpoint_and_the_policy_files(tmp_path, cache_env):
    """``timeout`` or a scheduler's SIGTERM mid-run: train.py ends the epoch in flight, evaluates,
    checkpoints, writes policy.npz and the curve, and exits with 128 + 15, naming the resume."""
    run_dir = tmp_path / "stopped"
    proc = subprocess.Popen(
        [sys.executable, "train.py", *TINY_CLI, "total_steps=400000", f"run_dir={run_dir}"],
        cwd=ROOT,
        env=cache_env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 600
    while not (run_dir / "checkpoints" / "80").is_dir():
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        assert time.time() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    err = proc.communicate(timeout=600)[1]
    assert proc.returncode == 128 + signal.SIGTERM, err[-2000:]
    assert f"resume={run_dir} continues it" in err
    last = logs.read_metrics(run_dir)[-1]
    steps = int(last["env_steps"])
    assert 80 < steps < 400000 and "eval/distance_m_20" in last
    assert max(int(p.name) for p in (run_dir / "checkpoints").iterdir()) == steps
    assert load_policy(run_dir / "policy.npz").info["env_steps"] == steps
    assert (run_dir / "learning_curve.png").is_file()


# -- train.py --------------------------------------------------------------------------------------


def test_the_tiny_run_s_command_line_composes_to_its_config():
    as_json = lambda cfg: json.loads(json.dumps(dataclasses.asdict(cfg)))  # tuples and lists alike
    assert as_json(cli.compose(TINY_CLI)) == as_json(tiny_config(None))


@pytest.mark.parametrize(
    "args, message",
    [
        (["foo=1"], "Key 'foo' not in"),
        (["algo=sac"], "Available options in 'algo'"),
        (["num_envs=many"], "num_envs"),
        (["env.obs=raw42"], "env.obs must be one of"),
        (
            ["env.physics_precision=tf32"],
            "env.physics_precision must be one of ['default', 'float32'], got 'tf32'",
        ),
        (["algo.gamma=1.5"], "algo.gamma must be a number in (0, 1], got 1.5"),
        (["resume=/nonexistent/run"], "resume=/nonexistent/run: no such folder"),
        (["algo=ppo", "num_envs=3"], "num_envs=3 must divide algo.batch_size * algo.num_minibatches"),
    ],
)
def test_train_py_refuses_bad_input_naming_it(args, message):
    out = subprocess.run(
        [sys.executable, "train.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode != 0
    assert message in out.stdout + out.stderr


@pytest.mark.parametrize(
    "preset, kind",
    [
        ("ddpg", ddpg.DDPGConfig),
        ("ddpg_report", ddpg.DDPGConfig),
        ("naf", "NAFConfig"),
        ("naf_report", "NAFConfig"),
        ("ppo", "PPOConfig"),
        ("ppo_report", "PPOConfig"),
    ],
)
def test_train_py_composes_each_preset_into_its_config(preset, kind):
    from hydra import compose, initialize

    with initialize(version_base=None, config_path=None):
        cfg = cli.to_train_config(
            compose("train", overrides=[f"algo={preset}", "algo.batch_size=64", "env.difficulty=2"])
        )
    assert type(cfg.algo).__name__ == (kind if isinstance(kind, str) else kind.__name__)
    assert cfg.algo.batch_size == 64 and cfg.env.difficulty == 2
    assert cfg.algo.gamma == cli.PRESETS[preset].gamma
