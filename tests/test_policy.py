"""The exported-policy format (l2r_jax.policy): the numpy forward pass is the trained network's,
files round-trip, and anything malformed is refused by name."""

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from l2r_jax.agents.networks import MLP
from l2r_jax.policy import PolicyFileError, brax_mlp_layers, flax_mlp_layers, load_policy, save_policy

ROOT = Path(__file__).parent.parent
ENV = {"difficulty": 2, "max_obstacles": 10, "quirks_2017": True, "frame_skip": 4, "max_episode_steps": 1000}


def perturbed(params, seed=1):
    """Params with noise on every leaf, so zero-initialized biases and unit LN scales count too."""
    leaves, tree = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(leaves))
    return jax.tree_util.tree_unflatten(
        tree, [x + 0.3 * jax.random.normal(k, x.shape) for x, k in zip(leaves, keys)]
    )


def random_layers(sizes, seed=0):
    rng = np.random.default_rng(seed)
    return [(rng.normal(size=(i, o)) / np.sqrt(i), rng.normal(size=o)) for i, o in zip(sizes[:-1], sizes[1:])]


def save_small(path, layers=None, **kwargs):
    """A valid raw41 DDPG policy, 41 -> 16 -> 18, with a normalizer; kwargs override."""
    args = dict(
        algo="ddpg",
        obs_layout="raw41",
        activation="relu",
        output="sigmoid",
        env=ENV,
        obs_mean=np.full(41, 0.5),
        obs_std=np.full(41, 2.0),
        info={"steps": 1000},
    )
    save_policy(path, layers or random_layers([41, 16, 18]), **{**args, **kwargs})
    return path


@pytest.fixture
def policy_file(tmp_path):
    return save_small(tmp_path / "policy.npz")


def arrays_of(path):
    with np.load(path, allow_pickle=False) as f:
        return dict(f)


def with_meta(arrays, **changes):
    return {**arrays, "meta": np.array(json.dumps({**json.loads(arrays["meta"][()]), **changes}))}


# --- the forward pass is the trained network's -------------------------------------------------


@pytest.mark.parametrize("activation", ["relu", "tanh", "swish"])
@pytest.mark.parametrize("layer_norm", [False, True])
def test_equals_the_flax_mlp_of_ddpg_and_naf(tmp_path, activation, layer_norm):
    net = MLP(hidden=[32, 32, 32], out=18, activation=activation, output="sigmoid", layer_norm=layer_norm)
    params = perturbed(net.init(jax.random.PRNGKey(0), jnp.zeros((1, 41))))
    rng = np.random.default_rng(0)
    mean, std = rng.normal(size=41), rng.uniform(0.5, 2.0, size=41)
    obs = rng.normal(size=(64, 41)).astype(np.float32) * 3

    layers, layer_norms = flax_mlp_layers(params)
    assert (layer_norms is not None) == layer_norm
    save_policy(
        tmp_path / "p.npz",
        layers,
        layer_norms=layer_norms,
        algo="ddpg",
        obs_layout="raw41",
        activation=activation,
        output="sigmoid",
        env=ENV,
        obs_mean=mean,
        obs_std=std,
    )
    policy = load_policy(tmp_path / "p.npz")

    expected = np.asarray(net.apply(params, (obs - mean.astype(np.float32)) / std.astype(np.float32)))
    np.testing.assert_allclose(policy(obs), expected, atol=1e-5)
    np.testing.assert_allclose(policy(obs[0]), expected[0], atol=1e-5)


def test_equals_the_deterministic_action_of_brax_ppo_mapped_to_0_1(tmp_path):
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    nets = ppo_networks.make_ppo_networks(
        41,
        18,
        preprocess_observations_fn=running_statistics.normalize,
        policy_hidden_layer_sizes=(32, 32, 32),
    )  # swish, tanh-normal
    obs = jax.random.normal(jax.random.PRNGKey(2), (64, 41)) * 3 + 1
    normalizer = running_statistics.update(running_statistics.init_state(jnp.zeros(41)), obs)
    policy_params = perturbed(nets.policy_network.init(jax.random.PRNGKey(0)))
    brax_action, _ = ppo_networks.make_inference_fn(nets)((normalizer, policy_params), deterministic=True)(
        obs, jax.random.PRNGKey(3)
    )

    layers = brax_mlp_layers(policy_params)
    assert layers[-1][0].shape == (32, 2 * 18)  # (loc, scale)
    save_policy(
        tmp_path / "p.npz",
        layers,
        algo="ppo",
        obs_layout="raw41",
        activation="swish",
        output="tanh01",
        env=ENV,
        obs_mean=normalizer.mean,
        obs_std=normalizer.std,
    )
    np.testing.assert_allclose(
        load_policy(tmp_path / "p.npz")(np.asarray(obs)), (np.asarray(brax_action) + 1) / 2, atol=1e-5
    )


def test_param_dicts_of_other_networks_are_refused():
    brax_style = {"params": {"hidden_0": {"kernel": np.zeros((41, 18)), "bias": np.zeros(18)}}}
    with pytest.raises(ValueError, match="not an l2r_jax.agents.networks.MLP"):
        flax_mlp_layers(brax_style)
    with_layer_norm = {
        "params": {**brax_style["params"], "LayerNorm_0": {"scale": np.ones(18), "bias": np.zeros(18)}}
    }
    with pytest.raises(ValueError, match="without layer norm"):
        brax_mlp_layers(with_layer_norm)


def test_actions_are_float32_in_0_1_for_one_obs_or_a_batch(policy_file):
    policy = load_policy(policy_file)
    obs = np.random.default_rng(0).normal(size=(5, 41)) * 100
    assert policy(obs).shape == (5, 18) and policy(obs).dtype == np.float32
    assert policy(obs[0]).shape == (18,)
    assert ((policy(obs) >= 0) & (policy(obs) <= 1)).all()
    for bad in (np.zeros(40), np.zeros((2, 3, 41)), np.zeros(())):
        with pytest.raises(ValueError, match=r"obs must have shape \[41\]"):
            policy(bad)


# --- files ----------------------------------------------------------------------------------------


def test_round_trip_keeps_meta_and_arrays(tmp_path):
    layers = random_layers([57, 8, 36])
    save_policy(
        tmp_path / "p.npz",
        layers,
        algo="ppo",
        obs_layout="transformed57",
        activation="tanh",
        output="tanh01",
        env=ENV,
        info={"steps": np.int64(12_000_000), "seed": 3},
    )
    policy = load_policy(tmp_path / "p.npz", obs_layout="transformed57")
    assert policy.meta == {
        "format": "l2r_jax.policy/1",
        "algo": "ppo",
        "obs_layout": "transformed57",
        "obs_size": 57,
        "action_size": 18,
        "activation": "tanh",
        "layer_norm": False,
        "output": "tanh01",
        "n_layers": 2,
        "env": ENV,
        "info": {"steps": 12_000_000, "seed": 3},
    }
    assert (policy.algo, policy.obs_size, policy.output, policy.env) == ("ppo", 57, "tanh01", ENV)
    for (w, b), (w0, b0) in zip(policy.layers, layers):
        np.testing.assert_array_equal(w, w0.astype(np.float32))
        np.testing.assert_array_equal(b, b0.astype(np.float32))
    np.testing.assert_array_equal(policy.obs_mean, np.zeros(57))  # no normalizer given
    np.testing.assert_array_equal(policy.obs_std, np.ones(57))
    with pytest.raises(ValueError, match="read-only"):
        policy.layers[0][0][0, 0] = 1.0


@pytest.mark.parametrize(
    "change, problem",
    [
        (
            dict(layers=random_layers([41, 16]) + random_layers([17, 18])),
            r"w1 has shape \(17, 18\), expected \(16, 18\)",
        ),
        (dict(obs_layout="transformed57"), r"w0 has shape \(41, 16\), expected \(57, 16\)"),
        (dict(output="tanh01"), r"w1 has shape \(16, 18\), expected \(16, 36\)"),
        (dict(obs_layout="raw42"), "unknown obs_layout 'raw42'"),
        (dict(activation="gelu"), "unknown activation 'gelu'"),
        (dict(output="linear"), "unknown output 'linear'"),
        (dict(obs_std=np.zeros(41)), "obs_std must be > 0"),
        (dict(obs_mean=np.full(41, np.nan)), "obs_mean has NaN or inf"),
        (dict(layer_norms=[(np.ones(15), np.zeros(15))]), r"ln0_scale has shape \(15,\), expected \(16,\)"),
    ],
)
def test_save_refuses_what_load_would_and_writes_nothing(tmp_path, change, problem):
    with pytest.raises(ValueError, match=problem):
        save_small(tmp_path / "p.npz", **change)
    assert os.listdir(tmp_path) == []


def test_write_is_atomic(tmp_path, monkeypatch):
    path = save_small(tmp_path / "p.npz")
    save_small(path, algo="naf")  # overwrites
    assert os.listdir(tmp_path) == ["p.npz"] and load_policy(path).algo == "naf"

    def crash(f, **arrays):
        f.write(b"PK\x03\x04 half a policy")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", crash)
    with pytest.raises(OSError, match="disk full"):
        save_small(path, algo="ppo")
    assert os.listdir(tmp_path) == ["p.npz"] and load_policy(path).algo == "naf"


def drop(arrays, key):
    return {k: v for k, v in arrays.items() if k != key}


MALFORMED = {  # case: (the file's arrays -> the written ones, the problem named)
    "missing key": (lambda a: drop(a, "w1"), r"missing arrays \['w1'\]"),
    "extra key": (
        lambda a: {**a, "ln0_scale": np.ones(16, np.float32)},
        r"unexpected arrays \['ln0_scale'\]",
    ),
    "wrong shape": (
        lambda a: {**a, "b0": np.zeros(15, np.float32)},
        r"b0 has shape \(15,\), expected \(16,\)",
    ),
    "wrong dtype": (lambda a: {**a, "w0": a["w0"].astype(np.float64)}, "w0 must be float32, got float64"),
    "not 2-D": (lambda a: {**a, "w0": a["w0"][None]}, r"w0 must be 2-D \[in, out\]"),
    "inf weight": (lambda a: {**a, "b1": np.full(18, np.inf, np.float32)}, "b1 has NaN or inf"),
    "zero std": (lambda a: {**a, "obs_std": np.zeros(41, np.float32)}, "obs_std must be > 0"),
    "no meta": (lambda a: drop(a, "meta"), "missing array 'meta'"),
    "meta not a string": (lambda a: {**a, "meta": np.zeros(3)}, "meta must be a 0-d unicode array"),
    "meta not JSON": (lambda a: {**a, "meta": np.array("{")}, "meta is not JSON"),
    "meta not an object": (lambda a: {**a, "meta": np.array("[]")}, "meta is not a JSON object"),
    "unknown format": (lambda a: with_meta(a, format="l2r_jax.policy/2"), "format is 'l2r_jax.policy/2'"),
    "meta key missing": (
        lambda a: {**a, "meta": np.array('{"format": "l2r_jax.policy/1"}')},
        r"meta lacks \['action_size'",
    ),
    "meta wrong type": (lambda a: with_meta(a, layer_norm=1), "meta layer_norm must be bool, got 1"),
    "unknown activation": (lambda a: with_meta(a, activation="gelu"), "unknown activation 'gelu'"),
    "unknown output": (lambda a: with_meta(a, output="linear"), "unknown output 'linear'"),
    "unknown layout": (lambda a: with_meta(a, obs_layout="raw42"), "unknown obs_layout 'raw42'"),
    "obs_size off layout": (lambda a: with_meta(a, obs_size=57), "meta obs_size is 57, expected 41"),
    "action_size": (lambda a: with_meta(a, action_size=22), "meta action_size is 22, expected 18"),
    "n_layers": (lambda a: with_meta(a, n_layers=3), r"missing arrays \['b2', 'w2'\]"),
}


@pytest.mark.parametrize("case", MALFORMED)
def test_malformed_files_are_refused_by_name(policy_file, case):
    rewrite, problem = MALFORMED[case]
    np.savez(policy_file, **rewrite(arrays_of(policy_file)))
    with pytest.raises(PolicyFileError, match=problem) as e:
        load_policy(policy_file)
    assert str(e.value).startswith(f"{policy_file}: ")


def test_a_different_layout_than_the_caller_feeds_is_refused(policy_file):
    assert load_policy(policy_file, obs_layout="raw41").obs_layout == "raw41"
    with pytest.raises(PolicyFileError, match="obs_layout is 'raw41', expected 'transformed57'"):
        load_policy(policy_file, obs_layout="transformed57")


def test_files_that_are_not_policy_archives_are_refused(tmp_path, policy_file):
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, meta=np.array({"format": "l2r_jax.policy/1"}, dtype=object))  # needs pickle to read
    text = tmp_path / "text.npz"
    text.write_text("not a policy\n")
    npy = tmp_path / "array.npz"
    with open(npy, "wb") as f:
        np.save(f, np.zeros(3))
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(policy_file.read_bytes()[: policy_file.stat().st_size // 2])
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")
    other_member = tmp_path / "other_member.npz"
    with zipfile.ZipFile(other_member, "w") as z:
        z.writestr("notes.txt", "not an array")
    for path, problem in [
        (pickled, "Object arrays cannot be loaded when allow_pickle=False"),
        (text, "not an .npz archive"),
        (npy, "not an .npz archive"),
        (empty, "not an .npz archive"),
        (truncated, "zip file"),
        (other_member, r"members \['notes.txt'\] are not .npy arrays"),
    ]:
        with pytest.raises(PolicyFileError, match=problem) as e:
            load_policy(path)
        assert str(e.value).startswith(f"{path}: ")
    with pytest.raises(FileNotFoundError):
        load_policy(tmp_path / "missing.npz")


def test_loads_and_runs_without_jax(policy_file):
    code = (
        "import sys, numpy as np, l2r_jax.policy as p; "
        f"print(p.load_policy({str(policy_file)!r})(np.zeros(41)).shape); "
        "print([m for m in ('jax', 'flax', 'brax') if m in sys.modules])"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.split("\n")[:2] == ["(18,)", "[]"]
