"""``python -m l2r_jax.fidelity``: the fidelity report, ``l2r_jax.opensim.fidelity``."""

from l2r_jax.opensim.fidelity import main

if __name__ == "__main__":
    main()
