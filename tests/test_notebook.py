"""notebooks/quickstart.ipynb: committed without outputs, and runs top to bottom at small sizes."""

import ast
import json
import sys
from pathlib import Path

import nbclient
import nbformat
from conftest import NUM_ENVS
from test_training import TINY, TINY_ALGO

from l2r_jax.policy import load_policy

ROOT = Path(__file__).resolve().parent.parent
NOTEBOOK = ROOT / "notebooks" / "quickstart.ipynb"
# a 20-step rollout of conftest's batch, training at test_training's tiny settings, 2 CPU-runner
# episodes: the rollout's and the training's programs are test_env's and test_training's, so that
# they compile once in the session (the compile cache)
assert TINY["num_envs"] == NUM_ENVS
SMALL = dict(
    NUM_ENVS=NUM_ENVS,
    ROLLOUT_STEPS=20,
    TOTAL_STEPS=TINY["total_steps"],
    STEPS_PER_EPOCH=TINY["steps_per_epoch"],
    LEARNING_STARTS=TINY_ALGO["learning_starts"],
    BATCH_SIZE=TINY_ALGO["batch_size"],
    REPLAY_SIZE=TINY_ALGO["replay_size"],
    LAYER_NORM=TINY_ALGO["layer_norm"],
    MIRROR=TINY_ALGO["mirror"],
    EVAL_ENVS=TINY["eval_envs"],
    EVAL_EPISODE_STEPS=TINY["eval_episode_steps"][0],
    EPISODES=2,
)


def _parameters_cell(nb) -> int:
    [index] = [i for i, c in enumerate(nb.cells) if "parameters" in c.metadata.get("tags", [])]
    return index


def test_committed_without_outputs():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(not c.outputs and c.execution_count is None for c in code)
    assert nb.metadata.kernelspec.name == "python3"


def test_runs_top_to_bottom_at_small_sizes(tmp_path, cache_env):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    index = _parameters_cell(nb)
    defined = {t.id for node in ast.parse(nb.cells[index].source).body for t in node.targets}
    assert set(SMALL) | {"RUN_DIR"} <= defined  # every override replaces a parameter (papermill-style)
    run_dir = tmp_path / "run"
    injected = [f"{k} = {v!r}" for k, v in {**SMALL, "RUN_DIR": str(run_dir)}.items()]
    injected.append(
        f"import sys; assert sys.executable == {sys.executable!r}, sys.executable  # this interpreter"
    )
    nb.cells.insert(index + 1, nbformat.v4.new_code_cell("\n".join(injected)))
    client = nbclient.NotebookClient(
        nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}
    )
    client.execute(env=cache_env)  # raises CellExecutionError naming the cell that failed

    policy = load_policy(run_dir / "policy.npz")
    assert policy.algo == "ddpg" and policy.obs_layout == "transformed57"
    assert policy.info["env_steps"] == SMALL["TOTAL_STEPS"]
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream" and o.name == "stdout")
    assert f"{SMALL['ROLLOUT_STEPS']} steps of {SMALL['NUM_ENVS']} envs" in text
    [runner] = [c for c in nb.cells if "run.main(" in c.source]
    runner_text = "".join(
        o.get("text", "") for o in runner.outputs if o.output_type == "stream" and o.name == "stdout"
    )
    *episodes, summary = [json.loads(line) for line in runner_text.splitlines() if line.startswith("{")]
    assert summary["summary"] is True and summary["episodes"] == SMALL["EPISODES"]
    assert [e["seed"] for e in episodes] == list(range(SMALL["EPISODES"]))
    assert all(e["steps"] > 0 for e in episodes)
    images = sum("image/png" in o.get("data", {}) for o in outputs)
    if "no video:" in text:  # no offscreen OpenGL here: rollout plot, learning curve, episode plot
        assert images == 3
    else:  # and the video (a frame at the reset, then every 2nd control step) and the frames
        assert episodes[0]["video_frames"] == 1 + episodes[0]["steps"] // 2
        assert (run_dir / "run.mp4").stat().st_size > 1000 and images == 4
        assert any("text/html" in o.get("data", {}) and "<video" in o["data"]["text/html"] for o in outputs)
