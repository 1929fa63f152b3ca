"""The ``opensim`` physics: OpenSim's muscle, path and contact laws, written once over ``xp``
(numpy or jax.numpy), and the physics step that applies them to MuJoCo's skeleton (``step``)."""
