"""PPO through brax's ppo.train, driven by train.py's driver on transformed57 with frame skip 2:
the normalizer warm-up, metrics, evaluation, checkpoints, warm resume, the time limit, a
policy.npz that acts as brax does; with the compat shim.

Tiny on purpose: 4 envs, sequences of 5 steps, 8 sequences per update (40 env steps), one epoch
over 2 minibatches; episodes of 20 control steps so that some finish (step limit: truncation);
the driver's run starts with a normalizer warm-up of 2 steps per env (8 env steps) and pays an
alive bonus of 0.01 m per env step."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
import pytest
from conftest import run_files

import l2r_jax
from l2r_jax.agents import ppo
from l2r_jax.envs.task import EnvConfig
from l2r_jax.policy import load_policy, save_policy
from l2r_jax.training import checkpoints, config, logs, loop, run_folder

TINY = dataclasses.replace(
    ppo.PRESETS["ppo_report"], unroll_length=5, batch_size=4, num_minibatches=2, num_updates_per_batch=1
)
NUM_ENVS = 4
WARMUP = 2 * NUM_ENVS  # env steps of the driver's normalizer warm-up
BONUS = 0.01  # m per env step survived, the driver's alive bonus
EPISODE = 20  # control steps
ENV_SETTINGS = {
    "difficulty": 0,
    "max_obstacles": 3,
    "obs": "transformed57",
    "frame_skip": 2,
    "quirks_2017": True,
    "max_episode_steps": EPISODE,
    "physics_precision": "float32",
    "physics": "opensim",
    "timestep": None,
    "solver_iterations": None,
    "ls_iterations": None,
    "model_path": None,
}


def finite(tree):
    return all(
        bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)
    )


@pytest.fixture(scope="module")
def raw_env():
    return l2r_jax.RunEnv(max_episode_steps=EPISODE)


def driver_config(run_dir, **overrides):
    """train.py's path on transformed57 with frame skip 2: the warm-up (8 env steps), then 3
    brax epochs (eval every 120, checkpoints every 80 env steps) of 2 updates; episodes of 20
    control steps = 10 env steps; the alive bonus."""
    return config.TrainConfig(
        algo=dataclasses.replace(TINY, normalizer_warmup=2, alive_bonus=BONUS),
        env=EnvConfig(obs="transformed57", frame_skip=2, max_episode_steps=EPISODE),
        num_envs=NUM_ENVS,
        total_steps=200,
        checkpoint_every=80,
        eval_every=120,
        eval_envs=2,
        eval_episode_steps=(EPISODE,),
        progress=False,
        run_dir=str(run_dir),
        **overrides,
    )


def checkpointed_params(run_dir, steps):
    with ocp.CheckpointManager((run_dir / "checkpoints").absolute()) as manager:
        return checkpoints.restore(
            manager, steps, lambda: {"params": ppo.init_params(TINY, 57), "wall_s": 0.0}
        )["params"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory, compile_cache):
    """The driver's run, then resumed (brax's epoch compiles again on resume: its logging
    callbacks keep it out of the compile cache; about a minute each on CPU)."""
    root = tmp_path_factory.mktemp("ppo")
    run_dir = root / "run"
    warmups, seen = [], {}
    real_warmup, real_train = ppo.warmup_params, ppo.train_ppo

    def warmup_spy(*args):
        warmups.append(real_warmup(*args))
        return warmups[-1]

    def train_spy(*args, **kwargs):
        seen.update(kwargs)
        return real_train(*args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(ppo, "warmup_params", warmup_spy)
        loop.train(driver_config(run_dir))
        first = logs.read_metrics(run_dir)
        mp.setattr(ppo, "train_ppo", train_spy)
        # eval_at (not a setting of the run: a resume may add it) at the resume's first epoch end
        loop.train(
            dataclasses.replace(
                driver_config(run_dir),
                resume=str(run_dir),
                run_dir=None,
                total_steps=400,
                eval_at=(WARMUP + 320,),
            )
        )
    return run_dir, first, seen, warmups


def test_a_fresh_run_fits_the_normalizer_to_the_warm_up_steps_first(runs):
    """Once, on the fresh run only (the resume starts from its checkpoint's normalizer)."""
    ((normalizer, policy, value),) = runs[3]
    assert int(normalizer.count.lo) == WARMUP and normalizer.mean.shape == (57,)
    assert 0.65 < float(normalizer.mean[1]) < 1.0  # pelvis y (m) of standing and falling bodies
    assert float(normalizer.std[1]) > 0 and float(normalizer.std[1]) != 1.0  # the initial state's std is 1
    template = ppo.init_params(TINY, 57)
    assert jax.tree.structure((policy, value)) == jax.tree.structure(template[1:]) and finite((policy, value))


def test_train_py_path_logs_evaluates_and_checkpoints_like_ddpg(runs):
    run_dir, rows = runs[:2]
    # the warm-up's 8 env steps, then 3 epochs of ceil((200 - 8) / 120) updates of 40 env steps
    assert [r["env_steps"] for r in rows] == [WARMUP + 80, WARMUP + 160, WARMUP + 240]
    assert [r["env_steps"] for r in rows if f"eval/distance_m_{EPISODE}" in r] == [WARMUP + 160, WARMUP + 240]
    for r in rows:
        for key in ("perf/env_steps_per_s", *(f"train/{k}" for k in ppo.LOSSES)):
            assert np.isfinite(r[key]), key
    assert (
        0 < rows[-1]["train/steps"] <= EPISODE and rows[-1]["train/steps"] % 2 == 0
    )  # control steps, 2 per env step
    assert np.isfinite(rows[-1]["train/distance_m"]) and 0 < rows[-1][f"eval/steps_{EPISODE}"] <= EPISODE
    for r in rows:  # the training reward is the distance plus the bonus of every env step but a fall
        steps, bonus = r["train/steps"] / 2, r["train/episode_reward"] - r["train/distance_m"]
        assert BONUS * (steps - 1) - 1e-4 <= bonus <= BONUS * steps + 1e-6
    assert {"config.json", "policy.npz", "policy_best.npz", "learning_curve.png", "tb"} <= {
        p.name for p in run_dir.iterdir()
    }


def test_the_learning_rate_is_logged_and_fixed_by_default(runs):
    assert all(r["train/learning_rate"] == pytest.approx(TINY.learning_rate) for r in runs[1])


def test_the_adaptive_kl_schedule_lowers_the_rate_where_the_kl_exceeds_its_target(raw_env, compile_cache):
    """With a target no update's KL stays under, every epoch's mean rate is below the one before
    and below the starting learning_rate (3 epochs of 2 updates of 2 SGD steps)."""
    cfg = dataclasses.replace(TINY, learning_rate_schedule="adaptive_kl", desired_kl=1e-12)
    rates = []
    ppo.train_ppo(
        raw_env,
        None,
        cfg,
        num_envs=NUM_ENVS,
        total_steps=3 * 2 * cfg.steps_per_update,
        num_epochs=3,
        progress_fn=lambda step, metrics, params: rates.append(metrics["train/learning_rate"]),
    )
    assert len(rates) == 3 and cfg.learning_rate > rates[0] > rates[1] > rates[2] > 0


def test_resume_warm_starts_from_the_last_checkpoint_and_continues_the_log(runs):
    run_dir, first, seen = runs[:3]
    rows = logs.read_metrics(run_dir)
    end = WARMUP + 240
    assert rows[:3] == first and [r["env_steps"] for r in rows[3:]] == [
        end + 80,
        end + 160,
    ]  # no second warm-up
    # eval_every=120 falls due at neither; eval_at adds end + 80, the last epoch evaluates anyway
    assert [r["env_steps"] for r in rows[3:] if f"eval/distance_m_{EPISODE}" in r] == [end + 80, end + 160]
    assert rows[3]["wall_s"] > first[-1]["wall_s"]
    assert sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir()) == [end, end + 80, end + 160]
    assert seen["total_steps"] == 400 - end and seen["seed"] == end  # seed + env steps done
    start = checkpointed_params(run_dir, end)
    assert finite(start) and jax.tree.structure(seen["restore_params"]) == jax.tree.structure(start)
    jax.tree.map(np.testing.assert_array_equal, seen["restore_params"], start)


def test_resume_refuses_a_time_limit_the_run_has_used_up(runs):
    """As for DDPG (test_training): ``max_minutes`` counts the run's training time before the resume too."""
    run_dir = runs[0]
    before = run_files(run_dir)
    cfg = dataclasses.replace(
        driver_config(run_dir), resume=str(run_dir), run_dir=None, total_steps=800, max_minutes=1e-6
    )
    with pytest.raises(run_folder.RunDirError, match="max_minutes=1e-06 counts its whole training time"):
        loop.train(cfg)
    assert run_files(run_dir) == before


def test_exported_policy_acts_as_brax_deterministic_policy_mapped_to_0_1(runs):
    run_dir = runs[0]
    params = checkpointed_params(run_dir, WARMUP + 400)
    policy = load_policy(run_dir / "policy.npz", obs_layout="transformed57")
    assert (policy.algo, policy.activation, policy.output, policy.env) == (
        "ppo",
        "tanh",
        "tanh01",
        ENV_SETTINGS,
    )
    assert (
        policy.info["env_steps"] == WARMUP + 400 and len(policy.layers) == 3
    )  # 2 hidden layers of 64 and the output
    np.testing.assert_allclose(policy.obs_mean, params[0].mean, rtol=1e-6)
    np.testing.assert_allclose(policy.obs_std, params[0].std, rtol=1e-6)

    noise = jax.random.normal(jax.random.PRNGKey(5), (32, 57))  # around (and far from) what training saw
    obs = params[0].mean + params[0].std * noise * jnp.linspace(0.1, 5.0, 32)[:, None]
    brax_action, _ = ppo.make_inference(TINY, 57)(params, deterministic=True)(obs, jax.random.PRNGKey(0))
    expected = (np.asarray(brax_action) + 1) / 2
    np.testing.assert_allclose(policy(np.asarray(obs)), expected, atol=1e-5)
    np.testing.assert_allclose(ppo.make_act(TINY, 57)(params, obs), expected, atol=1e-5)


@pytest.mark.parametrize("min_std", [0.001, 0.1])
def test_the_policy_s_std_is_at_least_policy_min_std(min_std):
    """Before its tanh: softplus of the network's std outputs plus the floor (brax's default 0.001)."""
    nets = ppo.network_factory(dataclasses.replace(TINY, policy_min_std=min_std))(57, 18)
    logits = jnp.concatenate([jnp.zeros(18), jnp.linspace(-60.0, 3.0, 18)])  # the std outputs, down to -60
    scale = nets.parametric_action_distribution.create_dist(logits).scale
    np.testing.assert_allclose(scale, jax.nn.softplus(logits[18:]) + min_std, rtol=1e-6)
    assert float(scale.min()) == pytest.approx(min_std)


def test_export_without_normalization_writes_the_identity(tmp_path):
    cfg = dataclasses.replace(TINY, normalize_obs=False, activation="swish")
    nets = ppo.network_factory(cfg)(41, 18)
    from brax.training.acme import running_statistics

    params = (running_statistics.init_state(jnp.zeros(41)), nets.policy_network.init(jax.random.PRNGKey(0)))
    save_policy(
        tmp_path / "p.npz",
        **ppo.policy_network(cfg, params),
        algo="ppo",
        obs_layout="raw41",
        env={**ENV_SETTINGS, "obs": "raw41"},
    )
    policy = load_policy(tmp_path / "p.npz")
    assert policy.activation == "swish" and (policy.obs_mean == 0).all() and (policy.obs_std == 1).all()
    obs = jax.random.normal(jax.random.PRNGKey(1), (16, 41)) * 3
    brax_action, _ = ppo.make_inference(cfg, 41)(params, deterministic=True)(obs, jax.random.PRNGKey(0))
    np.testing.assert_allclose(policy(np.asarray(obs)), (np.asarray(brax_action) + 1) / 2, atol=1e-5)


# -- configuration -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "field, value",
    [
        ("policy_hidden", ()),
        ("value_hidden", (64, 0)),
        ("activation", "gelu"),
        ("gamma", 0.0),
        ("gamma", 1.5),
        ("gae_lambda", -0.1),
        ("learning_rate", 0.0),
        ("clipping_epsilon", 0.0),
        ("reward_scale", -1.0),
        ("entropy_cost", -1e-3),
        ("max_grad_norm", -1.0),
        ("vf_loss_coefficient", -0.5),
        ("unroll_length", 0),
        ("batch_size", 0),
        ("num_minibatches", 0),
        ("num_updates_per_batch", 0),
        ("normalizer_warmup", -1),
        ("learning_rate_schedule", "cosine"),
        ("desired_kl", 0.0),
        ("policy_min_std", 0.0),
        ("alive_bonus", -0.01),
        ("fall_penalty", -1.0),
    ],
)
def test_bad_values_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=rf"^algo\.{field} "):
        dataclasses.replace(ppo.PRESETS["ppo"], **{field: value})


def test_presets():
    report, big = ppo.PRESETS["ppo_report"], ppo.PRESETS["ppo"]
    assert (report.policy_hidden, report.value_hidden, report.gamma, report.gae_lambda) == (
        (64, 64),
        (64, 64),
        0.99,
        0.95,
    )
    assert report.batch_size * report.unroll_length == 64 and report.steps_per_update == 2048
    assert (big.unroll_length, big.num_minibatches, big.num_updates_per_batch, big.entropy_cost) == (
        20,
        16,
        4,
        0.0,
    )
    assert big.steps_per_update == 81_920 and all(
        big.sequences_per_update % n == 0 for n in (1024, 2048, 4096)
    )
    assert (report.normalizer_warmup, big.normalizer_warmup, report.alive_bonus, big.alive_bonus) == (
        0,
        100,
        0,
        0.02,
    )
    with pytest.raises(ValueError, match="algo.normalizer_warmup .* 0 without algo.normalize_obs"):
        dataclasses.replace(big, normalize_obs=False)
    from omegaconf import OmegaConf  # train.py's Hydra configs hand lists back: still the same config

    assert all(OmegaConf.to_object(OmegaConf.structured(p)) == p for p in ppo.PRESETS.values())


def test_train_refuses_settings_brax_cannot_run(raw_env):
    with pytest.raises(
        ValueError, match=r"num_envs=3 must divide algo.batch_size \* algo.num_minibatches = 4 \* 2"
    ):
        ppo.train_ppo(raw_env, None, TINY, num_envs=3, total_steps=100)
    with pytest.raises(ValueError, match="eval_env needs auto_reset=False"):
        ppo.train_ppo(raw_env, raw_env, TINY, num_envs=4, total_steps=100)
    with pytest.raises(ValueError, match="total_steps must be an int >= 1"):
        ppo.train_ppo(raw_env, None, TINY, num_envs=4, total_steps=0)
