"""The converter's ``<custom>`` data of a compiled MJCF (``mjModel.numeric_*``, ``text_*``)."""

from __future__ import annotations

import mujoco
import numpy as np


def custom_numeric(m: mujoco.MjModel, name: str) -> np.ndarray:
    """The data of the MJCF's ``<custom><numeric name=...>`` (a copy); ValueError naming it if absent."""
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_NUMERIC, name)
    if i < 0:
        raise ValueError(f"model lacks custom numeric {name!r}: regenerate it with python -m l2r_jax.convert")
    return m.numeric_data[m.numeric_adr[i] : m.numeric_adr[i] + m.numeric_size[i]].copy()


def custom_text(m: mujoco.MjModel, name: str) -> str:
    """The data of the MJCF's ``<custom><text name=...>``; ValueError naming it if absent."""
    i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_TEXT, name)
    if i < 0:
        raise ValueError(f"model lacks custom text {name!r}: regenerate it with python -m l2r_jax.convert")
    start = m.text_adr[i]
    return bytes(m.text_data[start : start + m.text_size[i] - 1]).decode()
