"""One process of a 2-process DDPG run on bandits (test_data_parallel.py starts both):
``python multihost_train.py PROCESS_ID PORT RUN_DIR TOTAL_STEPS [resume]``."""

import sys

from conftest import Bandit  # tests/, on PYTHONPATH (test_data_parallel.py sets it)
from test_data_parallel import driver_config

from l2r_jax.training import config, loop

process_id, port, run_dir, total = int(sys.argv[1]), sys.argv[2], sys.argv[3], int(sys.argv[4])
loop._env = lambda cfg, auto_reset: Bandit(41, 18, auto_reset)
dist = config.DistributedSettings(
    coordinator_address=f"localhost:{port}", num_processes=2, process_id=process_id
)
where = dict(resume=run_dir) if sys.argv[5:] == ["resume"] else dict(run_dir=run_dir)
loop.train(driver_config(total_steps=total, num_devices=0, distributed=dist, **where))
