"""The training driver behind ``train.py``: configuration, run folder, logs, checkpoints,
evaluation and the loop that runs an algorithm in jitted epochs."""
