"""The learning algorithms: jitted DDPG and NAF on one off-policy loop, Brax's PPO, and their
networks, replay buffer, observation normalizer and data-parallel helpers."""
