"""One process of a 2-process DDPG run on bandits (test_data_parallel.py starts both):
``python multihost_train.py PROCESS_ID PORT RUN_DIR TOTAL_STEPS [resume]``."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # tests/: conftest's Bandit

from conftest import Bandit  # noqa: E402
from test_data_parallel import driver_config  # noqa: E402

from l2r_jax import training  # noqa: E402

process_id, port, run_dir, total = int(sys.argv[1]), sys.argv[2], sys.argv[3], int(sys.argv[4])
training._env = lambda cfg, auto_reset: Bandit(41, 18, auto_reset)
dist = training.DistributedSettings(coordinator_address=f"localhost:{port}", num_processes=2, process_id=process_id)
where = dict(resume=run_dir) if sys.argv[5:] == ["resume"] else dict(run_dir=run_dir)
training.train(driver_config(total_steps=total, num_devices=0, distributed=dist, **where))
