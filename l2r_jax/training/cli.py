"""``python train.py``'s command line: Hydra overrides composed over the ``TrainConfig`` schema and
the algorithm presets, with a resumed run's own settings for the keys not given.

``algo`` picks a preset (``ddpg``, ``naf``, ``ppo``: tuned for thousands of envs; ``ddpg_report``,
``naf_report``, ``ppo_report``: the report's), ``algo.<field>=value`` changes one of its
hyperparameters (``l2r_jax.agents.ddpg.DDPGConfig``, ``l2r_jax.agents.naf.NAFConfig``,
``l2r_jax.agents.ppo.PPOConfig``); the other keys are ``l2r_jax.training.config.TrainConfig``'s
and ``env.<field>`` ``l2r_jax.envs.task.EnvConfig``'s. A misspelt key or a bad value stops before
anything runs, with a message that names it. ``resume=DIR`` continues a run with its own settings
(``DIR/config.json``) for every key not given (``with_run_settings``).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf

from l2r_jax.agents import ddpg, naf, ppo
from l2r_jax.training import config, loop, run_folder

PRESETS = {**ddpg.PRESETS, **naf.PRESETS, **ppo.PRESETS}
DEFAULT_ALGO = "ddpg_report"  # small networks and batches: the CPU demo


@dataclasses.dataclass(frozen=True)
class Schema(config.TrainConfig):
    """TrainConfig with Hydra's defaults list (the algorithm preset is a config group)."""

    defaults: list = dataclasses.field(default_factory=lambda: [{"algo": DEFAULT_ALGO}, "_self_"])
    algo: Any = MISSING


def _editable(node):
    """Structured configs of frozen dataclasses are read-only; overrides must be able to set them."""
    OmegaConf.set_readonly(node, None)
    for key in node.keys() if isinstance(node, DictConfig) else range(len(node)):
        child = node._get_node(key)
        if isinstance(child, (DictConfig, ListConfig)):
            _editable(child)
    return node


cs = ConfigStore.instance()
for name, preset in PRESETS.items():
    cs.store(group="algo", name=name, node=_editable(OmegaConf.structured(preset)))
cs.store(name="train", node=_editable(OmegaConf.structured(Schema)))

# No Hydra output folders or log files: the run directory is ours (run_dir).
HYDRA_DEFAULTS = [
    "hydra.run.dir=.",
    "hydra.output_subdir=null",
    "hydra/job_logging=none",
    "hydra/hydra_logging=none",
]


# Settings of one launch, never taken from the resumed run's config.json.
NOT_RESUMED = ("run_dir", "resume", "devices", "distributed")


def with_run_settings(overrides: list[str]) -> list[str]:
    """``overrides`` after ``resume=DIR``'s run settings (``DIR/config.json``) for the keys they
    do not set, so that ``resume=DIR`` alone continues the run as it was started. Keys given
    win; ``loop.train`` refuses those that change the run (algo, env, num_envs, ...). An
    ``algo=`` given drops the run's algorithm settings; ``algo.<field>=`` only that field's."""
    pairs = [(key, value) for key, _, value in (o.partition("=") for o in overrides)]
    given = {key.lstrip("+~"): value for key, value in pairs}
    # ~resume deletes, resumes nothing
    resume = {key.lstrip("+"): value for key, value in pairs}.get("resume")
    if not resume or not (Path(resume) / "config.json").is_file():
        return list(overrides)  # loop.train names what is missing
    saved = config.saved_config(resume)
    run = []
    for key, value in saved.items():
        if key in NOT_RESUMED or key in given:
            continue
        if key == "algo":
            names = [n for n, p in PRESETS.items() if {f.name for f in dataclasses.fields(p)} == set(value)]
            if not names:
                raise ValueError(
                    f"resume={resume}: config.json's algo settings match no algorithm: {sorted(value)}"
                )
            run.append(f"algo={names[0]}")
        if isinstance(value, dict):
            run += [f"{key}.{k}={_override_value(v)}" for k, v in value.items() if f"{key}.{k}" not in given]
        else:
            run.append(f"{key}={_override_value(value)}")
    return run + list(overrides)


def _override_value(value) -> str:
    """A config value (as in config.json, or a dataclass field's tuple) in Hydra's override grammar."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_override_value(v) for v in value) + "]"
    return "'" + str(value).replace("\\", "\\\\").replace("'", "\\'") + "'"


def to_train_config(cfg: DictConfig) -> config.TrainConfig:
    """The validated TrainConfig of a composed Hydra config (raises ValueError on a bad value)."""
    schema = OmegaConf.to_object(cfg)
    fields = {f.name: getattr(schema, f.name) for f in dataclasses.fields(config.TrainConfig)}
    return config.TrainConfig(**fields)


def compose(overrides: list[str]) -> config.TrainConfig:
    """The TrainConfig that ``python train.py OVERRIDES...`` runs (for benchmarks and notebooks)."""
    with hydra.initialize(version_base=None, config_path=None):
        return to_train_config(hydra.compose("train", overrides=with_run_settings(overrides)))


@hydra.main(version_base=None, config_name="train")
def _run(cfg: DictConfig) -> None:
    try:
        train_cfg = to_train_config(cfg)
    except (ValueError, TypeError) as e:
        sys.exit(f"train.py: bad configuration: {e}")
    try:
        run_dir = loop.train(train_cfg)
    except run_folder.AlreadyTrained as e:
        print(f"train.py: {e}", file=sys.stderr)
        return
    except (run_folder.RunDirError, loop.TrainingDiverged) as e:
        sys.exit(f"train.py: {e}")
    except loop.TrainingInterrupted as e:
        print(f"train.py: {e}", file=sys.stderr)
        sys.exit(128 + e.signum)  # the shell's status of a process the signal ended
    print(f"run_dir: {run_dir}")


def main() -> None:
    """``python train.py OVERRIDES...``: the run's settings on resume, no Hydra output folders, then ``_run``."""
    try:
        args = with_run_settings(sys.argv[1:])
    except ValueError as e:
        sys.exit(f"train.py: {e}")
    given = {arg.split("=")[0] for arg in args}
    sys.argv[1:] = args + [d for d in HYDRA_DEFAULTS if d.split("=")[0] not in given]
    _run()
