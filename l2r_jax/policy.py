"""Exported policies: a deterministic MLP in one ``.npz`` that runs with numpy alone (no JAX, no pickle).

File format ``l2r_jax.policy/1``, an ``.npz`` archive (read with ``allow_pickle=False``) holding

- ``meta``: a JSON object as a 0-d unicode array, with
  ``format`` ("l2r_jax.policy/1"), ``algo`` (str: "ddpg", "naf", "ppo", ...),
  ``obs_layout`` ("raw41": the graded 41-value observation, or "transformed57"), ``obs_size``
  (41 or 57, by layout), ``action_size`` (18), ``activation`` ("relu", "tanh" or "swish" =
  x * sigmoid(x)), ``layer_norm`` (bool), ``output`` ("sigmoid" or "tanh01"), ``n_layers``
  (int >= 1), ``env`` (dict of env settings: difficulty, max_obstacles, quirks_2017,
  frame_skip, max_episode_steps, ...) and ``info`` (dict, free-form: training steps, ...);
- ``w{i}`` [in, out] and ``b{i}`` [out] for i in range(n_layers): the Dense layers;
- ``ln{i}_scale``, ``ln{i}_bias`` [out] for each hidden layer i < n_layers - 1, iff ``layer_norm``;
- ``obs_mean``, ``obs_std`` [obs_size]: the observation normalizer (std already includes any
  epsilon; zeros and ones when there is none).

Every array is float32 and finite, and ``obs_std > 0``. The forward pass is

    x = (obs - obs_mean) / obs_std
    x = act(LN_i(x @ w{i} + b{i}))             for each hidden layer i
    y = x @ w{n-1} + b{n-1}
    action = sigmoid(y)                         output "sigmoid" (l2r_jax.agents.networks.MLP: DDPG, NAF)
    action = (tanh(y[:18]) + 1) / 2             output "tanh01" (Brax PPO: y = (loc, scale) [36];
                                                tanh(loc), its deterministic action, mapped to [0, 1])

where LN_i (only with ``layer_norm``) is ``flax.linen.LayerNorm``: (z - mean) / sqrt(var + 1e-6)
* ln{i}_scale + ln{i}_bias over the last axis. Actions are muscle excitations in [0, 1].
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from l2r_jax.envs.task import OBS_LAYOUTS

FORMAT = "l2r_jax.policy/1"
ACTION_SIZE = 18
LAYER_NORM_EPS = 1e-6  # flax's default, which l2r_jax.agents.networks uses


def _sigmoid(x):
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # no overflow for large |x|


ACTIVATIONS = {"relu": lambda x: np.maximum(x, 0.0), "tanh": np.tanh, "swish": lambda x: x * _sigmoid(x)}
OUTPUTS = {"sigmoid": _sigmoid, "tanh01": lambda y: 0.5 * (np.tanh(y[..., :ACTION_SIZE]) + 1.0)}
OUTPUT_SIZES = {"sigmoid": ACTION_SIZE, "tanh01": 2 * ACTION_SIZE}
_META_TYPES = {
    "format": str,
    "algo": str,
    "obs_layout": str,
    "obs_size": int,
    "action_size": int,
    "activation": str,
    "layer_norm": bool,
    "output": str,
    "n_layers": int,
    "env": dict,
    "info": dict,
}

Layer = tuple[np.ndarray, np.ndarray]  # (kernel [in, out], bias [out]) or (scale [out], bias [out])


class PolicyFileError(ValueError):
    """A policy file that is unreadable or breaks the format; the message names the file."""


@dataclasses.dataclass(frozen=True, eq=False)
class Policy:
    """A loaded policy: ``policy(obs)`` maps obs [obs_size] or [batch, obs_size] to actions
    [18] or [batch, 18], float32 in [0, 1]. Arrays are read-only."""

    meta: Mapping[str, Any]
    layers: tuple[Layer, ...]
    layer_norms: tuple[Layer, ...]  # empty without layer_norm
    obs_mean: np.ndarray
    obs_std: np.ndarray

    algo = property(lambda self: self.meta["algo"])
    obs_layout = property(lambda self: self.meta["obs_layout"])
    obs_size = property(lambda self: self.meta["obs_size"])
    action_size = property(lambda self: self.meta["action_size"])
    activation = property(lambda self: self.meta["activation"])
    output = property(lambda self: self.meta["output"])
    env = property(lambda self: self.meta["env"])
    info = property(lambda self: self.meta["info"])

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim not in (1, 2) or x.shape[-1] != self.obs_size:
            raise ValueError(
                f"obs must have shape [{self.obs_size}] or [batch, {self.obs_size}], got {x.shape}"
            )
        act = ACTIVATIONS[self.activation]
        x = (x - self.obs_mean) / self.obs_std
        for i, (w, b) in enumerate(self.layers[:-1]):
            x = x @ w + b
            if self.layer_norms:
                scale, bias = self.layer_norms[i]
                n = x.shape[-1]  # np.add.reduce / n: x.mean's arithmetic without its Python overhead
                centred = x - np.add.reduce(x, -1, keepdims=True) / n
                var = np.add.reduce(centred * centred, -1, keepdims=True) / n
                x = centred / np.sqrt(var + np.float32(LAYER_NORM_EPS)) * scale + bias
            x = act(x)
        w, b = self.layers[-1]
        return OUTPUTS[self.output](x @ w + b).astype(np.float32)


def flax_mlp_layers(params: Mapping) -> tuple[list[Layer], list[Layer] | None]:
    """(layers, layer_norms or None) of an ``l2r_jax.agents.networks.MLP`` param dict (``dense_i``,
    ``norm_i``; optionally wrapped in ``{"params": ...}``), as numpy float32."""
    params = params.get("params", params)
    n = _count(params, "dense_")
    n_norms = _count(params, "norm_")
    if set(params) != {f"dense_{i}" for i in range(n)} | {f"norm_{i}" for i in range(n_norms)}:
        raise ValueError(f"not an l2r_jax.agents.networks.MLP param dict: keys {sorted(params)}")
    if n_norms not in (0, n - 1):
        raise ValueError(f"{n_norms} layer norms for {n - 1} hidden layers")
    layers = [_pair(params[f"dense_{i}"], "kernel") for i in range(n)]
    return layers, [_pair(params[f"norm_{i}"], "scale") for i in range(n_norms)] or None


def brax_mlp_layers(params: Mapping) -> list[Layer]:
    """Layers of a ``brax.training.networks.MLP`` param dict (``hidden_i``; optionally wrapped in
    ``{"params": ...}``), e.g. Brax PPO's policy params; its normalizer's ``mean`` and ``std`` are
    ``save_policy``'s ``obs_mean``, ``obs_std``. Brax's layer norm (after the activation) is refused."""
    params = params.get("params", params)
    n = _count(params, "hidden_")
    if set(params) != {f"hidden_{i}" for i in range(n)}:
        raise ValueError(f"not a Brax MLP param dict without layer norm: keys {sorted(params)}")
    return [_pair(params[f"hidden_{i}"], "kernel") for i in range(n)]


def save_policy(
    path,
    layers: Sequence[Layer],
    *,
    algo: str,
    obs_layout: str,
    activation: str,
    output: str,
    env: dict,
    obs_mean=None,
    obs_std=None,
    layer_norms: Sequence[Layer] | None = None,
    info: dict | None = None,
) -> None:
    """Write a policy file atomically (a temp file in the same folder, then ``os.replace``).
    Raises ValueError, writing nothing, for anything ``load_policy`` would refuse."""
    obs_size = OBS_LAYOUTS.get(obs_layout, 0)
    meta = {
        "format": FORMAT,
        "algo": algo,
        "obs_layout": obs_layout,
        "obs_size": obs_size,
        "action_size": ACTION_SIZE,
        "activation": activation,
        "layer_norm": bool(layer_norms),
        "output": output,
        "n_layers": len(layers),
        "env": env,
        "info": info or {},
    }
    arrays = {
        "meta": np.array(json.dumps(meta, default=_json_scalar)),
        "obs_mean": np.zeros(obs_size) if obs_mean is None else obs_mean,
        "obs_std": np.ones(obs_size) if obs_std is None else obs_std,
    }
    for i, (w, b) in enumerate(layers):
        arrays[f"w{i}"], arrays[f"b{i}"] = w, b
    for i, (scale, bias) in enumerate(layer_norms or ()):
        arrays[f"ln{i}_scale"], arrays[f"ln{i}_bias"] = scale, bias
    arrays = {k: v if k == "meta" else np.array(v, dtype=np.float32) for k, v in arrays.items()}  # copies
    _parse(arrays)
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp's 0600 would make the policy private
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise


def load_policy(path, obs_layout: str | None = None) -> Policy:
    """Read and validate a policy file; ``obs_layout``, if given, is the layout the caller feeds.
    Raises PolicyFileError naming the file and the problem (FileNotFoundError if it is missing)."""
    with open(path, "rb") as f:
        try:
            if f.read(4) != b"PK\x03\x04":  # else np.load would read an .npy or try pickle
                raise ValueError("not an .npz archive (no zip header)")
            f.seek(0)
            with np.load(f, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
            if other := sorted(k for k, v in arrays.items() if not isinstance(v, np.ndarray)):
                raise ValueError(f"members {other} are not .npy arrays")
            policy = _parse(arrays)
        except (
            ValueError,
            OSError,
            EOFError,
            NotImplementedError,
            zipfile.BadZipFile,
        ) as e:  # corrupt zips too
            raise PolicyFileError(f"{path}: {e or type(e).__name__}") from e
    if obs_layout is not None and obs_layout != policy.obs_layout:
        raise PolicyFileError(f"{path}: obs_layout is {policy.obs_layout!r}, expected {obs_layout!r}")
    return policy


def _parse(arrays: Mapping[str, np.ndarray]) -> Policy:
    """The Policy of a file's arrays; ValueError for the first problem found."""
    meta = _parse_meta(arrays.get("meta"))
    n, hidden = meta["n_layers"], range(meta["n_layers"] - 1)
    expected = {"meta", "obs_mean", "obs_std"} | {f"{k}{i}" for i in range(n) for k in "wb"}
    if meta["layer_norm"]:
        expected |= {f"ln{i}_{k}" for i in hidden for k in ("scale", "bias")}
    if missing := expected - set(arrays):
        raise ValueError(f"missing arrays {sorted(missing)}")
    if unexpected := set(arrays) - expected:
        raise ValueError(f"unexpected arrays {sorted(unexpected)}")
    size, shapes = meta["obs_size"], {}
    for i in range(n):
        w = arrays[f"w{i}"]
        if w.ndim != 2:
            raise ValueError(f"w{i} must be 2-D [in, out], got shape {w.shape}")
        out = OUTPUT_SIZES[meta["output"]] if i == n - 1 else w.shape[1]
        shapes.update({f"w{i}": (size, out), f"b{i}": (out,), f"ln{i}_scale": (out,), f"ln{i}_bias": (out,)})
        size = out
    shapes.update(obs_mean=(meta["obs_size"],), obs_std=(meta["obs_size"],))
    for k in (k for k in shapes if k in expected):  # layer by layer, then the normalizer
        a = arrays[k]
        if a.dtype != np.float32:
            raise ValueError(f"{k} must be float32, got {a.dtype}")
        if a.shape != shapes[k]:
            raise ValueError(f"{k} has shape {a.shape}, expected {shapes[k]}")
        if not np.isfinite(a).all():
            raise ValueError(f"{k} has NaN or inf")
        a.setflags(write=False)
    if not (arrays["obs_std"] > 0).all():
        raise ValueError("obs_std must be > 0")
    layers = tuple((arrays[f"w{i}"], arrays[f"b{i}"]) for i in range(n))
    norms = (
        tuple((arrays[f"ln{i}_scale"], arrays[f"ln{i}_bias"]) for i in hidden) if meta["layer_norm"] else ()
    )
    return Policy(meta, layers, norms, arrays["obs_mean"], arrays["obs_std"])


def _parse_meta(meta) -> dict:
    if meta is None:
        raise ValueError("missing array 'meta'")
    if meta.shape != () or meta.dtype.kind != "U":
        raise ValueError(f"meta must be a 0-d unicode array, got {meta.dtype} of shape {meta.shape}")
    try:
        meta = json.loads(meta[()])
    except json.JSONDecodeError as e:
        raise ValueError(f"meta is not JSON: {e}") from None
    if not isinstance(meta, dict):
        raise ValueError("meta is not a JSON object")
    if meta.get("format") != FORMAT:
        raise ValueError(f"format is {meta.get('format')!r}, expected {FORMAT!r}")
    if missing := set(_META_TYPES) - set(meta):
        raise ValueError(f"meta lacks {sorted(missing)}")
    for k, t in _META_TYPES.items():
        if type(meta[k]) is not t:  # not isinstance: bool is an int
            raise ValueError(f"meta {k} must be {t.__name__}, got {meta[k]!r}")
    for k, allowed in (("obs_layout", OBS_LAYOUTS), ("activation", ACTIVATIONS), ("output", OUTPUTS)):
        if meta[k] not in allowed:
            raise ValueError(f"unknown {k} {meta[k]!r}, expected one of {sorted(allowed)}")
    for k, value in (("obs_size", OBS_LAYOUTS[meta["obs_layout"]]), ("action_size", ACTION_SIZE)):
        if meta[k] != value:
            raise ValueError(f"meta {k} is {meta[k]}, expected {value}")
    if meta["n_layers"] < 1:
        raise ValueError(f"n_layers must be >= 1, got {meta['n_layers']}")
    return meta


def _count(params: Mapping, prefix: str) -> int:
    return sum(k.startswith(prefix) for k in params)


def _pair(p: Mapping, first: str) -> Layer:
    if set(p) != {first, "bias"}:
        raise ValueError(f"expected params {first!r} and 'bias', got {sorted(p)}")
    return np.asarray(p[first], dtype=np.float32), np.asarray(p["bias"], dtype=np.float32)


def _json_scalar(o):
    if isinstance(o, np.generic):  # e.g. an np.int64 step count in info
        return o.item()
    raise TypeError(f"{type(o).__name__} is not JSON serializable")
