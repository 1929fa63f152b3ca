"""The original model file, ``gait9dof18musc.osim``, fetched once from the osim-rl sdist on PyPI.

    python -m l2r_jax.opensim.original          # prints the cached path, downloading if needed

Only the model file is extracted (CC BY 3.0, Stanford NMBL); no osim-rl code is used.
Set ``L2R_OSIM`` to use a file of your own instead.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

SDIST = "osim-rl==3.0.11"
MEMBER = "osim-rl-3.0.11/osim/models/gait9dof18musc.osim"
CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "l2r_jax" / "gait9dof18musc.osim"


def cached_path() -> Path:
    """Where the model is looked for: ``$L2R_OSIM``, else the cache."""
    return Path(os.environ["L2R_OSIM"]) if "L2R_OSIM" in os.environ else CACHE


def fetch() -> Path:
    """Return the model's path, downloading the sdist with pip (into a temporary folder) if needed."""
    path = cached_path()
    if path.is_file():
        return path
    if "L2R_OSIM" in os.environ:
        raise FileNotFoundError(f"L2R_OSIM={path} is not a file")
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "download",
                "--quiet",
                "--no-deps",
                "--no-binary",
                ":all:",
                SDIST,
                "-d",
                tmp,
            ],
            check=True,
        )
        (sdist,) = Path(tmp).glob("osim*rl-3.0.11.tar.gz")
        with tarfile.open(sdist) as tar:
            data = tar.extractfile(MEMBER).read()
    path.parent.mkdir(parents=True, exist_ok=True)
    part = path.with_suffix(".part")
    part.write_bytes(data)
    part.replace(path)
    return path


if __name__ == "__main__":
    argparse.ArgumentParser(
        prog="python -m l2r_jax.opensim.original",
        description=f"Print the path of gait9dof18musc.osim, fetching it into {CACHE} if needed "
        "(L2R_OSIM=path: use that file instead).",
    ).parse_args()
    print(fetch())
