"""What a run ran on: package versions, devices and host CPU, one JSON line per start of a run
(``run_dir/system.jsonl``), so that a run's numbers can be told apart by the machine and stack
that produced them (a command that repeats bit for bit on one host gave other numbers on another
host or venv: benchmarks/results/2026-12-18_cpu_ppo)."""

from __future__ import annotations

import functools
import json
import os
import platform
import time
from importlib import metadata
from pathlib import Path

PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax", "orbax-checkpoint", "numpy")


@functools.cache  # the host does not change under a process
def _cpuinfo() -> str:
    try:
        return Path("/proc/cpuinfo").read_text()  # Linux only
    except OSError:
        return ""


def cpu_model() -> str:
    """The host CPU's model name (Linux: /proc/cpuinfo), else what ``platform`` knows."""
    for line in _cpuinfo().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def system_info() -> dict:
    """The stack and machine of this process; starts JAX's backends (``jax.devices()``) if not yet started."""
    import jax  # here, so that ``cpu_model`` serves the numpy-only CPU runner without importing JAX

    cpuinfo = _cpuinfo()
    return {
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "python": platform.python_version(),
        "packages": {name: _version(name) for name in PACKAGES},
        "backend": jax.default_backend(),
        "devices": [d.device_kind for d in jax.devices()],
        "process_count": jax.process_count(),
        "cpu": cpu_model(),
        "cpu_count": os.cpu_count(),
        "avx512": "avx512f" in cpuinfo.split()
        if cpuinfo
        else None,  # the CPU's widest vectors: XLA's code differs
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def append_system_record(path: Path, env_steps: int):
    """Append this process's ``system_info()``, tagged with the env step the run (re)starts at."""
    with Path(path).open("a") as f:
        f.write(json.dumps({"env_steps": env_steps, **system_info()}) + "\n")
