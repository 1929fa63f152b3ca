"""``python -m l2r_jax.convert``: the converter, ``l2r_jax.opensim.convert``."""

import sys

from l2r_jax.opensim.convert import main

if __name__ == "__main__":
    sys.exit(main())
