"""The CPU runner (``python -m l2r_jax.run``): CLI, refusals, frame skip, rendering, and parity with MJX."""

import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from l2r_jax.envs.cpu_env import CpuRunEnv
from l2r_jax.envs.obstacles import obstacles_2017
from l2r_jax.envs.task import OBS_LAYOUTS
from l2r_jax.envs.transform import transformed_observation
from l2r_jax.policy import load_policy, save_policy
from l2r_jax.run import main, make_env, noise_rng, policy_observation, run_episode, run_episodes

ROOT = Path(__file__).resolve().parent.parent
# subprocess.run forks and execs at once: safe, though JAX (once initialized) warns of any fork.
pytestmark = pytest.mark.filterwarnings("ignore:os.fork\\(\\) was called:RuntimeWarning")
ROUND2 = {
    "difficulty": 2,
    "max_obstacles": 10,
    "quirks_2017": True,
    "max_episode_steps": 1000,
    "physics": "opensim",
}
FRAME_SKIP = 2


def random_policy(
    path, obs_layout="transformed57", frame_skip=FRAME_SKIP, env=None, seed=0, scale=1.0, hidden=32
):
    """A tanh MLP, weights N(0, scale^2 / fan_in), output bias logit(0.1): it stands 1.2-1.5 s."""
    rng = np.random.default_rng(seed)
    n = OBS_LAYOUTS[obs_layout]
    layers = [
        (rng.normal(0, scale / math.sqrt(n), (n, hidden)), np.zeros(hidden)),
        (rng.normal(0, scale / math.sqrt(hidden), (hidden, 18)), np.full(18, -2.2)),
    ]
    save_policy(
        path,
        layers,
        algo="test",
        obs_layout=obs_layout,
        activation="tanh",
        output="sigmoid",
        env={**ROUND2, "frame_skip": frame_skip, **(env or {})},
    )
    return load_policy(path)


@pytest.fixture(scope="module")
def policy_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("policies")
    for layout in OBS_LAYOUTS:
        random_policy(folder / f"{layout}.npz", layout)
    return {layout: folder / f"{layout}.npz" for layout in OBS_LAYOUTS}


def _lines(out: str):
    return [json.loads(line) for line in out.strip().splitlines()]


def test_transformed57_is_the_shared_transform():
    """The runner's transformed57 (a few numpy calls, obstacles ahead from the env) is
    ``transform.transformed_observation`` bit for bit, with the pelvis before, among and past
    the obstacles of a course, and on a course with no obstacle slots."""
    for env in (CpuRunEnv(difficulty=2, max_obstacles=10), CpuRunEnv()):
        prev = env.reset(seed=4)
        rng = np.random.default_rng(4)
        xs = np.linspace(-1.0, env.obstacles[:, 0].max(initial=0.0) + 1.0, 80)
        seen = set()
        for x in xs:
            raw = prev + rng.normal(0, 0.01, prev.shape)
            raw[1] = x
            got = policy_observation("transformed57", raw, prev, env)
            np.testing.assert_array_equal(
                got, transformed_observation(np, raw, prev, env.obstacles, env.active)
            )
            seen.add(tuple(got[48:57:3] == 100.0))  # which of the three obstacle rows are padding
            prev = raw
        assert seen == (
            {(False,) * 3, (False, False, True), (False, True, True), (True,) * 3}
            if env.n_slots
            else {(True,) * 3}
        )


def test_cli_prints_one_line_per_episode_and_a_summary(policy_files, capsys):
    assert (
        main(
            [
                str(policy_files["transformed57"]),
                "--episodes",
                "2",
                "--seed",
                "7",
                "--max-episode-steps",
                "30",
            ]
        )
        == 0
    )
    *episodes, summary = _lines(capsys.readouterr().out)
    assert [e["episode"] for e in episodes] == [0, 1] and [e["seed"] for e in episodes] == [7, 8]
    for e in episodes:
        assert {"episode", "seed", "distance_m", "steps", "score", "fell", "difficulty"} <= set(e)
        assert e["steps"] == 30 and e["fell"] is False and e["truncated"] is True and e["difficulty"] == 2
        assert e["distance_m"] - 1e-3 < e["score"] < e["distance_m"]  # progress less the ligament penalty
    assert summary["summary"] is True and summary["episodes"] == 2 and summary["frame_skip"] == FRAME_SKIP
    assert summary["mean_distance_m"] == pytest.approx(np.mean([e["distance_m"] for e in episodes]))
    assert summary["obs_layout"] == "transformed57" and summary["max_obstacles"] == 10


def test_cli_allows_another_difficulty_and_says_so(policy_files, capsys):
    assert main([str(policy_files["raw41"]), "--difficulty", "0", "--max-episode-steps", "5"]) == 0
    captured = capsys.readouterr()
    assert "difficulty 0" in captured.err and "trained at difficulty 2" in captured.err
    episode, summary = _lines(captured.out)
    assert episode["difficulty"] == 0 and summary["policy_difficulty"] == 2


def test_episodes_side_by_side_give_the_results_of_one_at_a_time(policy_files):
    """``run_episodes`` (``--batch``): lockstep envs, the laws evaluated for all at once, each env
    taking the next seed as its episode ends: the same numbers, in seed order."""
    policy = load_policy(policy_files["transformed57"])
    seeds = [3, 4, 5, 6, 7]
    alone = [run_episode(policy, make_env(policy, max_episode_steps=40), s) for s in seeds]
    envs = [make_env(policy, max_episode_steps=40) for _ in range(2)]
    assert run_episodes(policy, envs, seeds) == alone
    assert len({r["distance_m"] for r in alone}) == len(seeds)  # five different courses


def test_action_noise_is_drawn_from_each_episodes_seed(policy_files):
    """``--action-noise``: each new action gets N(0, sd^2) on its excitations from ``noise_rng(seed)``,
    so an episode's noise depends on its seed alone: the same alone or side by side, different per
    seed, and recorded as the actions applied."""
    policy = load_policy(policy_files["transformed57"])
    seeds = [3, 4, 5]
    noisy = [
        run_episode(policy, make_env(policy, max_episode_steps=40), s, record=True, action_noise=0.05)
        for s in seeds
    ]
    envs = [make_env(policy, max_episode_steps=40) for _ in range(2)]
    side_by_side = run_episodes(policy, envs, seeds, record=True, action_noise=0.05)
    for a, b in zip(noisy, side_by_side):
        np.testing.assert_array_equal(a["trajectory"]["actions"], b["trajectory"]["actions"])
    quiet = run_episode(policy, make_env(policy, max_episode_steps=40), 3, record=True)
    applied, clean = noisy[0]["trajectory"], quiet["trajectory"]
    # the first action acts on the same reset observation: it differs by the first noise draw
    first_noise = noise_rng(3).standard_normal(18) * 0.05
    np.testing.assert_allclose(applied["actions"][0] - clean["actions"][0], first_noise, atol=1e-6)
    assert noisy[0]["distance_m"] != quiet["distance_m"]


def test_cli_action_noise_goes_into_the_summary_and_is_checked(policy_files, capsys):
    path = str(policy_files["raw41"])
    assert main([path, "--max-episode-steps", "5", "--action-noise", "0.01"]) == 0
    assert _lines(capsys.readouterr().out)[-1]["action_noise"] == 0.01
    for bad in ("-0.1", "2", "nan"):
        with pytest.raises(SystemExit) as stop:
            main([path, "--action-noise", bad])
        assert stop.value.code == 2
        assert "--action-noise must be in [0, 1]" in capsys.readouterr().err


def test_cli_runs_a_policy_on_its_own_physics_and_warns_on_another(tmp_path, policy_files, capsys):
    """A policy file records its physics; one from before the setting was trained on "mujoco"."""
    policy = load_policy(policy_files["raw41"])
    older = {k: v for k, v in policy.env.items() if k != "physics"}
    save_policy(
        tmp_path / "old.npz",
        list(policy.layers),
        algo="test",
        obs_layout="raw41",
        activation="tanh",
        output="sigmoid",
        env=older,
    )
    assert main([str(tmp_path / "old.npz"), "--max-episode-steps", "3"]) == 0
    captured = capsys.readouterr()
    assert _lines(captured.out)[-1]["physics"] == "mujoco" and "warning" not in captured.err
    assert main([str(policy_files["raw41"]), "--max-episode-steps", "3", "--physics", "mujoco"]) == 0
    captured = capsys.readouterr()
    assert _lines(captured.out)[-1]["physics"] == "mujoco"
    assert "warning: running on the mujoco physics a policy trained on the opensim physics" in captured.err


def test_episode_e_runs_the_graded_course_of_seed_s_plus_e(policy_files):
    policy = load_policy(policy_files["raw41"])
    env = make_env(policy, max_episode_steps=2)
    trajectory = run_episode(policy, env, 12, record=True)["trajectory"]
    obstacles, (left, right) = obstacles_2017(12, 2, 10)
    np.testing.assert_allclose(trajectory["raw_obs"][0, 36:41], [left, right, *obstacles[0]], atol=1e-12)


TRAINED_PPO = ROOT / "benchmarks/results/2026-12-15_cpu_ppo/J/policy_best.npz"


def test_a_trained_ppo_policy_runs_on_the_cpu_runner_as_it_ran_in_training(capsys):
    """Run J's exported PPO policy (brax-trained, MJX on a CPU; its evaluation: 10.49 m in 500
    steps, no falls) runs on plain C MuJoCo: the export, the transform and the CPU simulation agree
    closely enough for a running gait to keep running."""
    assert main([str(TRAINED_PPO), "--episodes", "1", "--max-episode-steps", "500"]) == 0
    episode, summary = _lines(capsys.readouterr().out)
    assert summary["obs_layout"] == "transformed57" and summary["difficulty"] == 0
    assert episode["fell"] is False and episode["steps"] == 500
    assert episode["distance_m"] == pytest.approx(10.49, abs=0.5)


def _write_npz(path, **arrays):
    np.savez(path, **arrays)
    return path


def test_cli_refuses_bad_files_with_one_line_and_exit_2(tmp_path, policy_files, capsys):
    good = dict(np.load(policy_files["raw41"]))
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a policy at all")
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(policy_files["raw41"].read_bytes()[:200])
    mismatched = _write_npz(
        tmp_path / "mismatched.npz", **{**good, "w0": good["w0"][:40]}
    )  # 40 rows for 41 inputs
    meta = json.loads(str(good["meta"]))
    wrong_actions = _write_npz(
        tmp_path / "actions.npz", **{**good, "meta": np.array(json.dumps({**meta, "action_size": 17}))}
    )
    bad_env = tmp_path / "bad_env.npz"
    random_policy(bad_env, "raw41", env={"difficulty": 7})
    cases = {
        garbage: "no zip header",
        truncated: "",
        mismatched: "w0 has shape",
        wrong_actions: "action_size",
        bad_env: "difficulty",
        tmp_path / "missing.npz": "No such file",
        tmp_path: "",
    }
    for path, reason in cases.items():
        assert main([str(path)]) == 2, path
        captured = capsys.readouterr()
        assert captured.out == "" and captured.err.count("\n") == 1, (path, captured.err)
        assert captured.err.startswith("error: ") and reason in captured.err and str(path) in captured.err


def test_refusal_exits_2_without_traceback_and_without_jax(tmp_path, policy_files):
    """As a process: ``python -m l2r_jax.run``; a good run never imports JAX."""
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"PK\x03\x04 broken zip")
    bad = subprocess.run(
        [sys.executable, "-m", "l2r_jax.run", str(garbage)], cwd=ROOT, capture_output=True, text=True
    )
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and bad.stderr.startswith("error: ")
    code = textwrap.dedent(f"""
        import runpy, sys
        sys.argv = ["l2r_jax.run", {str(policy_files["transformed57"])!r}, "--max-episode-steps", "10"]
        try:
            runpy.run_module("l2r_jax.run", run_name="__main__")
        except SystemExit as e:
            assert e.code in (0, None), e.code
        loaded = sorted(m for m in sys.modules if m.split(".")[0] in ("jax", "jaxlib", "brax", "flax"))
        assert not loaded, loaded
    """)
    good = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True)
    assert good.returncode == 0, good.stderr
    assert json.loads(good.stdout.splitlines()[0])["steps"] == 10


def test_frame_skip_repeats_each_action_and_first_velocities_are_zero(tmp_path):
    policy = random_policy(tmp_path / "p.npz", "transformed57", frame_skip=3)
    env = make_env(policy, max_episode_steps=10)
    out = run_episode(policy, env, 0, record=True)
    t = out["trajectory"]
    assert out["steps"] == 10 and t["actions"].shape == (10, 18) and t["policy_obs"].shape == (4, 57)
    for start in (0, 3, 6):
        np.testing.assert_array_equal(
            t["actions"][start : start + 3], np.broadcast_to(t["actions"][start], (3, 18))
        )
    assert not np.array_equal(t["actions"][0], t["actions"][3])
    np.testing.assert_array_equal(t["policy_obs"][0, 34:46], 0)  # prev = obs on the first step
    np.testing.assert_allclose(
        t["policy_obs"][1, 34:36],
        (t["raw_obs"][3, 22:24] - t["raw_obs"][2, 22:24]) / 0.01,
        rtol=1e-5,
        atol=1e-5,
    )  # head velocity over the last control step
    assert out["score"] == pytest.approx(t["rewards"].sum()) and t["raw_obs"].shape == (11, 41)


# -- video and plot -----------------------------------------------------------------------------

RENDER_SCRIPT = """
import sys
from l2r_jax import render
why = render.probe()
if why is not None:
    print("SKIP " + why)
    sys.exit(0)
from l2r_jax.run import main
policy, folder = sys.argv[1], sys.argv[2]
assert main([policy, "--max-episode-steps", "20", "--render-every", "1", "--width", "320", "--height", "240",
             "--video", folder + "/run.mp4", "--plot", folder + "/run.png"]) == 0
assert main([policy, "--max-episode-steps", "20", "--render-every", "4", "--width", "160", "--height", "120",
             "--video", folder + "/run.gif"]) == 0
print("backend " + render.gl_backend())
"""


def test_video_and_plot_of_an_episode(tmp_path, policy_files):
    imageio = pytest.importorskip("imageio.v2")
    pytest.importorskip("imageio_ffmpeg")
    from PIL import Image, ImageSequence

    r = subprocess.run(
        [sys.executable, "-c", RENDER_SCRIPT, str(policy_files["transformed57"]), str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    if r.stdout.startswith("SKIP "):
        pytest.skip(f"no OpenGL backend renders here: {r.stdout[5:].strip()}")
    mp4_run, _, gif_run, _ = [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]
    assert mp4_run["video_frames"] == 21 and gif_run["video_frames"] == 6  # the reset, then every 1 / 4 steps
    with imageio.get_reader(tmp_path / "run.mp4", format="FFMPEG") as reader:
        assert reader.count_frames() == 21 and reader.get_meta_data()["size"] == (320, 240)
        assert reader.get_meta_data()["fps"] == pytest.approx(100)
        frame = reader.get_data(20)
    assert frame.shape == (240, 320, 3) and frame.std() > 5  # not blank
    with Image.open(tmp_path / "run.gif") as gif:  # Pillow merges identical frames, adding their durations
        durations = [f.info["duration"] for f in ImageSequence.Iterator(gif)]
        assert gif.size == (160, 120) and 2 <= len(durations) <= 6 and sum(durations) == pytest.approx(6 * 40)
    plot = imageio.imread(tmp_path / "run.png")
    assert plot.shape[:2] == (900, 1000) and plot.std() > 5


# -- the same trajectory as the MJX env --------------------------------------------------------

AGENT_STEPS = 64  # x frame skip 2: 128 control steps; both random policies stand >= 120
COMPARED = 50  # agent steps compared: 100 control steps, all before the fall


@pytest.fixture(scope="module")
def mjx_closed_loop():
    """Jitted ``run(obstacles, strength, raw_params, t57_params, use_raw)``: the MJX env wrapped as
    training wraps it (transformed57, frame skip 2, no auto-reset), each action from the same MLP
    evaluated in jnp on MJX's own observations: raw41 (``info["raw_obs"]``) or transformed57."""
    import jax
    import jax.numpy as jnp

    from l2r_jax.envs.wrappers import make_env as make_mjx_env

    env = make_mjx_env(obs="transformed57", frame_skip=FRAME_SKIP, auto_reset=False, **ROUND2)

    def forward(params, x):  # Policy.__call__ for tanh hidden layers and a sigmoid output
        layers, mean, std = params
        x = (x - mean) / std
        for w, b in layers[:-1]:
            x = jnp.tanh(x @ w + b)
        w, b = layers[-1]
        return 0.5 * (1.0 + jnp.tanh(0.5 * (x @ w + b)))

    @jax.jit
    def run(obstacles, strength, raw_params, t57_params, use_raw):
        state = env.reset(jax.random.PRNGKey(0), obstacles, strength)

        def body(s, _):
            raw = s.info["raw_obs"]
            obs = jnp.where(
                use_raw, jnp.pad(raw, (0, s.obs.shape[0] - raw.shape[0])), s.obs
            )  # the policy's input
            action = jnp.where(use_raw, forward(raw_params, raw), forward(t57_params, s.obs))
            nxt = env.step(s, action)
            return nxt, (nxt.info["raw_obs"], obs, action, nxt.reward, nxt.done)

        return jax.lax.scan(body, state, None, length=AGENT_STEPS)[1]

    def params(policy):
        return (
            [(jnp.asarray(w), jnp.asarray(b)) for w, b in policy.layers],
            jnp.asarray(policy.obs_mean),
            jnp.asarray(policy.obs_std),
        )

    return run, params


@pytest.mark.parametrize("seed", [0])
def test_same_trajectory_as_the_mjx_env(policy_files, mjx_closed_loop, seed):
    """Closed loop on both sides, one policy per layout; MJX float32 vs C MuJoCo float64.

    Measured over 100 control steps (seeds 0, 1, 2, 5, both layouts; the OpenSim-like physics):
    positions agree to 6.1e-5 (m, rad), pelvis x, y to 1.5e-5 m, velocities to 8.5e-4 (m/s, rad/s),
    excitations to 3.5e-5, policy observations to 8.5e-4, rewards per agent step to 3.8e-6 m; the
    bounds are 5x or more those.
    """
    run, params = mjx_closed_loop
    policies = {layout: load_policy(path) for layout, path in policy_files.items()}
    obstacles, strength = obstacles_2017(seed, 2, 10)
    velocity = np.zeros(41, bool)
    velocity[[3, 4, 5, *range(12, 18), 20, 21]] = True
    for layout, policy in policies.items():
        raw_m, obs_m, act_m, rew_m, done_m = (
            np.asarray(a)
            for a in run(
                obstacles,
                np.asarray(strength),
                params(policies["raw41"]),
                params(policies["transformed57"]),
                layout == "raw41",
            )
        )
        cpu = run_episode(policy, make_env(policy), seed, record=True)
        t = cpu["trajectory"]
        assert cpu["fell"] and cpu["steps"] > FRAME_SKIP * COMPARED, cpu
        raw_c = t["raw_obs"][FRAME_SKIP::FRAME_SKIP][:COMPARED]  # after each agent step
        raw_m = raw_m[:COMPARED]
        np.testing.assert_allclose(
            t["policy_obs"][0], obs_m[0, : policy.obs_size], atol=1e-5, err_msg="at the reset"
        )
        np.testing.assert_allclose(raw_c[:, 1:3], raw_m[:, 1:3], atol=6e-4, err_msg=f"{layout}: pelvis x, y")
        np.testing.assert_allclose(
            raw_c[:, ~velocity], raw_m[:, ~velocity], atol=1e-3, err_msg=f"{layout}: positions"
        )
        np.testing.assert_allclose(
            raw_c[:, velocity], raw_m[:, velocity], atol=5e-3, err_msg=f"{layout}: velocities"
        )
        np.testing.assert_allclose(
            t["actions"][::FRAME_SKIP][:COMPARED], act_m[:COMPARED], atol=2e-4, err_msg=f"{layout}: actions"
        )
        np.testing.assert_allclose(
            t["policy_obs"][:COMPARED],
            obs_m[:COMPARED, : policy.obs_size],
            atol=5e-3,
            err_msg=f"{layout}: policy observations",
        )
        agent_rewards = np.add.reduceat(t["rewards"], np.arange(0, cpu["steps"], FRAME_SKIP))
        np.testing.assert_allclose(agent_rewards[:COMPARED], rew_m[:COMPARED], atol=5e-5)
        cpu_end = math.ceil(cpu["steps"] / FRAME_SKIP)  # agent steps until the fall
        mjx_end = int(np.argmax(done_m > 0)) + 1 if done_m.any() else None
        if cpu_end <= AGENT_STEPS - 1:
            assert mjx_end is not None and abs(mjx_end - cpu_end) <= 1, (layout, cpu_end, mjx_end)
        else:
            assert mjx_end is None or mjx_end >= AGENT_STEPS - 1, (layout, cpu_end, mjx_end)


# -- on OpenSim 4.6 (--sim opensim) ---------------------------------------------------------------


@pytest.fixture(scope="module")
def opensim():
    return pytest.importorskip(
        "opensim", reason="--sim opensim runs OpenSim 4.6: pip install -e '.[reference]'"
    )


def json_lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.startswith("{")]


def test_the_runner_on_opensim_prints_what_it_prints_on_mujoco(opensim, tmp_path, capsys):
    path = tmp_path / "p.npz"
    random_policy(path, env={"difficulty": 0, "max_obstacles": 3})
    runs = {}
    for sim, extra in (("mujoco", []), ("opensim", ["--jobs", "2"])):
        assert main([str(path), "--sim", sim, "--episodes", "2", "--max-episode-steps", "50", *extra]) == 0
        runs[sim] = json_lines(capsys.readouterr().out)
    mujoco, opensim_run = runs["mujoco"], runs["opensim"]
    assert [set(r) for r in opensim_run] == [set(r) for r in mujoco]
    assert [r["steps"] for r in opensim_run[:2]] == [50, 50] and not any(r["fell"] for r in opensim_run[:2])
    summary = opensim_run[-1]
    assert (summary["sim"], summary["physics"], summary["physics_trained_on"]) == ("opensim", None, "opensim")
    assert summary["episodes"] == 2 and summary["steps_per_s"] > 0
    # the same course and policy: the two simulators stay within a few cm over 0.5 s
    assert abs(summary["mean_distance_m"] - mujoco[-1]["mean_distance_m"]) < 0.05


def test_opensim_and_the_mjx_env_start_from_the_same_observation(opensim, flat, tmp_path):
    policy = random_policy(tmp_path / "p.npz", "raw41", env={"difficulty": 0})
    reference = make_env(policy, "opensim").reset(seed=0)
    np.testing.assert_allclose(reference, np.asarray(flat.reset_batch().obs[0]), atol=2e-4)


def test_the_runner_names_what_sim_opensim_needs(tmp_path, capsys, monkeypatch):
    path = tmp_path / "p.npz"
    random_policy(path)
    monkeypatch.setitem(sys.modules, "opensim", None)  # as where OpenSim is not installed
    assert main([str(path), "--sim", "opensim"]) == 2
    [line] = capsys.readouterr().err.splitlines()
    assert line.startswith("error: --sim opensim: ReferenceEnv needs OpenSim 4.6") and "[reference]" in line
