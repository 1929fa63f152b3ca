"""Bad input gets an error naming it, never a silent wrong result (issue 50): the runner's output
paths, ``RunEnv.step``'s action shape, and the Gymnasium env stepped past an episode's end."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from l2r_jax.policy import save_policy
from l2r_jax.run import main


def _unwritable_folder(tmp_path):
    """A folder this process cannot create files in: a read-only one, else (root ignores modes)
    /sys; None when there is none."""
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(0o555)
    for candidate in (folder, "/sys"):
        try:
            open(os.path.join(candidate, "probe"), "w").close()
        except OSError:
            return str(candidate)
        os.remove(os.path.join(candidate, "probe"))
    return None


def test_runner_refuses_an_output_it_cannot_write_before_the_episode(tmp_path, capsys):
    """--video / --plot in a missing or unwritable folder, under a file, or with a suffix they
    cannot be written as: exit 2 with one ``error:`` line naming the path, and no episode run."""
    policy = tmp_path / "p.npz"
    rng = np.random.default_rng(0)
    save_policy(
        policy,
        [(rng.normal(0, 0.1, (41, 8)), np.zeros(8)), (rng.normal(0, 0.1, (8, 18)), np.zeros(18))],
        algo="test",
        obs_layout="raw41",
        activation="tanh",
        output="sigmoid",
        env={"max_episode_steps": 5},
    )
    (tmp_path / "a_file").write_text("")
    bad = [
        ("--video", tmp_path / "missing" / "run.mp4"),
        ("--plot", tmp_path / "missing" / "run.png"),
        ("--video", tmp_path / "a_file" / "run.gif"),
        ("--video", tmp_path / "run.avi"),
        ("--plot", tmp_path / "run.txt"),
    ]
    unwritable = _unwritable_folder(tmp_path)
    if unwritable is not None:
        bad += [("--video", f"{unwritable}/run.mp4"), ("--plot", f"{unwritable}/run.png")]
    for flag, path in bad:
        assert main([str(policy), flag, str(path)]) == 2, (flag, path)
        captured = capsys.readouterr()
        assert captured.out == "", (flag, path)  # no episode ran
        assert captured.err.startswith(f"error: {flag} {path}: ") and captured.err.count("\n") == 1, (
            captured.err
        )
    if unwritable is None:
        pytest.skip("the other cases pass; no folder here refuses this process a file")


def test_run_env_step_refuses_an_action_of_another_shape(flat):
    """Shapes are static: the check raises when step is traced (``jax.eval_shape``, no compile),
    naming the action and both shapes, batched or not, vmapped or not; NaN actions still pass."""
    env = flat.env
    one = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    batch = jax.eval_shape(jax.vmap(env.reset), jax.random.split(jax.random.PRNGKey(0), 8))
    f32 = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)
    cases = [
        (env.step, one, f32(17), "(18,), got (17,)"),
        (env.step, one, f32(), "(18,), got ()"),
        (env.step, one, f32(1, 18), "(18,), got (1, 18)"),
        (env.step, batch, f32(8), "(8, 18) (the state's batch shape (8,) + (18,)), got (8,)"),
        (env.step, batch, f32(8, 1), "(8, 18) (the state's batch shape (8,) + (18,)), got (8, 1)"),
        (env.step, batch, f32(18), "(8, 18) (the state's batch shape (8,) + (18,)), got (18,)"),
        (jax.vmap(env.step), batch, f32(8, 17), "(18,), got (17,)"),
        (jax.vmap(env.step), batch, f32(8), "(18,), got ()"),
        (jax.vmap(env.step, in_axes=(0, None)), batch, f32(8), "(18,), got (8,)"),
    ]
    for fn, state, action, message in cases:
        with pytest.raises(ValueError) as e:
            jax.eval_shape(fn, state, action)
        assert str(e.value) == f"action must have shape {message}", (action.shape, str(e.value))
    out = jax.eval_shape(env.step, one, jnp.full(18, jnp.nan))  # replaced by 0 and counted, as before
    assert out.obs.shape == (41,) and out.info["nonfinite_actions"].shape == ()


def test_gym_env_step_after_the_episode_ended_asks_for_reset():
    """Terminated or truncated, ``step`` raises naming ``reset()`` instead of simulating on."""
    gym = pytest.importorskip("gymnasium")
    import l2r_jax.gym_env  # noqa: F401  (registers L2R-v0)

    env = gym.make("L2R-v0", frame_skip=3, episode_steps=4)
    env.reset(seed=0)
    assert env.step(np.full(18, 0.1, np.float32))[2:4] == (False, False)
    assert env.step(np.full(18, 0.1, np.float32))[2:4] == (False, True)  # 3 + 1 control steps
    with pytest.raises(RuntimeError, match=r"ended \(terminated or truncated\): call reset\(\)"):
        env.step(np.full(18, 0.1, np.float32))
    assert env.unwrapped.sim.steps == 4  # not simulated
    env = gym.make("L2R-v0", frame_skip=3)
    env.reset(seed=0)
    terminated = truncated = False
    while not (terminated or truncated):  # falls within ~1.5 s
        _, _, terminated, truncated, _ = env.step(np.zeros(18, np.float32))
    assert terminated
    steps = env.unwrapped.sim.steps
    with pytest.raises(RuntimeError, match=r"call reset\(\)"):
        env.step(np.zeros(18, np.float32))
    assert env.unwrapped.sim.steps == steps
    env.reset(seed=1)
    assert env.step(np.zeros(18, np.float32))[2:4] == (False, False)
