"""NAF (l2r_jax.agents.naf): Q's quadratic form against numpy, the Bellman loss, the Polyak target, the
whole off-policy loop on a bandit, config errors, and the exported action net's layout."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from l2r_jax.agents import naf, offpolicy
from l2r_jax.agents.networks import MLP
from l2r_jax.agents.replay import Transition
from l2r_jax.policy import flax_mlp_layers, load_policy, save_policy


def perturbed(params, seed, scale=0.3):
    """Noise on every leaf, so zero biases count and L's diagonal is not all exp(~0)."""
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda x: x + scale * rng.normal(size=x.shape).astype(np.float32), params)


@pytest.fixture(scope="module")
def small():
    """A NAF for 4 observations and 3 actions, tau 0.5, with a target V unlike the online V."""
    cfg = dataclasses.replace(naf.PRESETS["naf_report"], tau=0.5)
    agent = naf.NAF(cfg, obs_size=4, action_size=3)
    state = jax.jit(agent.init)(jax.random.PRNGKey(0))
    state = state.replace(params=perturbed(state.params, 1), target_value=perturbed(state.target_value, 2))
    return agent, state


def batch_of(n=5, seed=3):
    k = jax.random.split(jax.random.PRNGKey(seed), 3)
    return Transition(
        obs=jax.random.normal(k[0], (n, 4)),
        action=jax.random.uniform(k[1], (n, 3)),
        reward=jnp.arange(float(n)),
        discount=jnp.array([0.99, 0.99, 0.0, 0.99, 0.5])[:n],
        next_obs=jax.random.normal(k[2], (n, 4)),
    )


def test_q_is_v_minus_the_quadratic_form_of_l_lt(small):
    agent, state = small
    batch = batch_of()
    p = state.params
    v = np.asarray(agent.value.apply(p["value"], batch.obs))[:, 0]
    mu = np.asarray(agent.mu.apply(p["mu"], batch.obs))
    entries = np.asarray(agent.l.apply(p["l"], batch.obs), np.float64)
    assert entries.shape == (5, 6)
    q, v_q = jax.jit(agent.q)(p, batch.obs, batch.action)
    lowers = agent.heads(p, batch.obs)[2]
    u = np.asarray(batch.action)
    for b in range(5):
        e = entries[b]  # diagonal first (bounded exp), then the strict lower triangle row by row
        d = np.exp(5.0 * np.tanh(e[:3] / 5.0))
        lower = np.array([[d[0], 0, 0], [e[3], d[1], 0], [e[4], e[5], d[2]]])
        d = u[b] - mu[b]
        np.testing.assert_allclose(q[b], v[b] - 0.5 * d @ lower @ lower.T @ d, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(lowers[b], lower, rtol=1e-5)
    np.testing.assert_allclose(v_q, v, rtol=1e-6)


def test_loss_and_gradients_stay_finite_on_observations_of_100(monkeypatch):
    """An absent obstacle is observed 100 m ahead: unnormalized, the paper's exp(l) overflows
    float32 in the report's networks (57 observations, 18 actions); the bounded diagonal does not."""
    agent = naf.NAF(naf.PRESETS["naf_report"], obs_size=57, action_size=18)
    state = agent.init(jax.random.PRNGKey(1))
    k = jax.random.split(jax.random.PRNGKey(1), 2)
    obs = jnp.where(
        jnp.arange(57) % 3 == 0, 100.0, jax.random.normal(k[0], (8, 57))
    )  # x of "no obstacle" and more
    batch = Transition(
        obs=obs,
        action=jax.random.uniform(k[1], (8, 18)),
        reward=jnp.ones(8),
        discount=jnp.ones(8),
        next_obs=obs,
    )

    def loss_and_grads():
        (loss, _), grads = jax.value_and_grad(agent.loss, has_aux=True)(state.params, state, batch)
        return [loss, *jax.tree.leaves(grads)]

    assert all(bool(jnp.all(jnp.isfinite(x))) for x in loss_and_grads())
    diagonal = jnp.diagonal(agent.heads(state.params, obs)[2], axis1=-2, axis2=-1)
    assert float(diagonal.max()) <= np.exp(naf.LOG_DIAG_BOUND) * (1 + 1e-6)  # float32
    monkeypatch.setattr(naf, "LOG_DIAG_BOUND", 1e9)  # exp(l), unbounded
    assert not all(bool(jnp.all(jnp.isfinite(x))) for x in loss_and_grads())


def test_p_is_positive_definite_and_q_peaks_at_mu(small):
    agent, state = small
    obs = jax.random.normal(jax.random.PRNGKey(4), (16, 4))
    v, mu, lower = agent.heads(state.params, obs)
    p = np.einsum("bij,bkj->bik", np.asarray(lower, np.float64), np.asarray(lower, np.float64))
    assert np.all(np.linalg.eigvalsh(p) > 0)
    q_at_mu, _ = agent.q(state.params, obs, mu)
    np.testing.assert_allclose(q_at_mu, v, rtol=1e-6)
    for seed in range(3):
        u = jax.random.uniform(jax.random.PRNGKey(10 + seed), mu.shape)
        q, _ = agent.q(state.params, obs, u)
        assert np.all(np.asarray(q) < np.asarray(v))


def test_loss_is_the_mean_squared_bellman_error_against_the_target_v(small):
    agent, state = small
    batch = batch_of()
    q, _ = agent.q(state.params, batch.obs, batch.action)
    v_next = agent.value.apply(state.target_value, batch.next_obs)[:, 0]
    expected = np.mean(
        (np.asarray(q) - (np.arange(5.0) + np.asarray(batch.discount) * np.asarray(v_next))) ** 2
    )
    loss, _ = agent.loss(state.params, state, batch)
    np.testing.assert_allclose(loss, expected, rtol=1e-5)
    # the online V is not the target: the same loss with it differs
    online = agent.loss(state.params, state.replace(target_value=state.params["value"]), batch)[0]
    assert abs(float(online) - float(expected)) > 1e-3


def test_update_lowers_the_loss_and_moves_the_target_v_by_tau(small):
    agent, state = small
    batch = batch_of()
    update = jax.jit(agent.update)
    new, metrics = update(state, batch, jax.random.PRNGKey(0))
    assert set(metrics) == {"train/critic_loss", "train/q", "train/v"}
    np.testing.assert_allclose(
        metrics["train/critic_loss"], agent.loss(state.params, state, batch)[0], rtol=1e-6
    )
    assert all(np.isfinite(float(x)) for x in metrics.values())
    expected = jax.tree.map(lambda t, o: 0.5 * t + 0.5 * o, state.target_value, new.params["value"])
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6), new.target_value, expected)
    for _ in range(20):
        new, _ = update(new, batch, jax.random.PRNGKey(0))
    assert agent.loss(new.params, new, batch)[0] < metrics["train/critic_loss"]


def test_naf_learns_the_best_action_of_a_bandit(bandit):
    """The whole loop (acting, noise, buffer, updates) on a problem with a known answer."""
    cfg = dataclasses.replace(
        naf.PRESETS["naf_report"], learning_starts=64, batch_size=64, ou_sigma=0.3, gamma=0.9, tau=0.05
    )
    env, agent = bandit, naf.NAF(cfg, 3, 2)
    state = offpolicy.init(cfg, env, agent, 16, jax.random.PRNGKey(0))
    state, metrics = offpolicy.make_epoch(cfg, env, agent, "raw41", 200)(state)  # one epoch: one compile
    action = agent.policy(agent.policy_params(state.agent), jnp.ones((1, 3)))
    np.testing.assert_allclose(action, 0.7, atol=0.02)
    assert metrics["episodes"] == 16 * 200
    assert {"train/critic_loss", "train/q", "train/v"} <= set(metrics)


@pytest.mark.parametrize(
    "field, value",
    [
        ("lr", 0.0),
        ("tau", 0.0),
        ("tau", 1.5),
        ("value_hidden", ()),
        ("action_hidden", (32, 0)),
        ("l_hidden", ()),
        ("batch_size", 0),
        ("gamma", 1.5),
    ],
)
def test_config_errors_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"algo.{field}"):
        dataclasses.replace(naf.PRESETS["naf"], **{field: value})


@pytest.mark.parametrize("layer_norm", [False, True])
def test_policy_params_are_the_action_mlp_and_export(tmp_path, layer_norm):
    cfg = dataclasses.replace(naf.PRESETS["naf_report"], layer_norm=layer_norm)
    agent = naf.NAF(cfg, obs_size=41, action_size=18)
    state = agent.init(jax.random.PRNGKey(0))
    params = agent.policy_params(state)
    inner = params["params"]
    assert set(params) == {"params"}
    assert {k for k in inner if k.startswith("dense_")} == {"dense_0", "dense_1", "dense_2", "dense_3"}
    assert [inner[f"dense_{i}"]["kernel"].shape for i in range(4)] == [(41, 32), (32, 32), (32, 16), (16, 18)]
    assert len(agent.heads(state.params, jnp.zeros((1, 41)))[2][0]) == 18
    assert agent.l.apply(state.params["l"], jnp.zeros((1, 41))).shape == (1, 171)

    layers, norms = flax_mlp_layers(jax.device_get(params))
    assert len(layers) == 4 and (norms is not None) == layer_norm
    obs = np.random.default_rng(0).normal(size=(6, 41)).astype(np.float32)
    expected = MLP(cfg.action_hidden, 18, output="sigmoid", layer_norm=layer_norm).apply(
        params, jnp.asarray(obs)
    )
    np.testing.assert_allclose(agent.policy(params, jnp.asarray(obs)), expected, rtol=1e-6)
    save_policy(
        tmp_path / "naf.npz",
        layers,
        layer_norms=norms,
        algo="naf",
        obs_layout="raw41",
        activation="relu",
        output="sigmoid",
        env={},
    )
    np.testing.assert_allclose(load_policy(tmp_path / "naf.npz")(obs), expected, atol=1e-5)
