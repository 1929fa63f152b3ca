"""Offscreen rendering of the CPU simulation (``mujoco.Renderer``), episode videos and plots.

    python -m l2r_jax.render          # which OpenGL backend works here (exit 1 when none does)

Headless (no ``DISPLAY``), MuJoCo needs ``MUJOCO_GL=egl`` or ``MUJOCO_GL=osmesa`` set before
``mujoco`` is imported. Importing this module (as ``l2r_jax.run`` and ``l2r_jax.gym_env`` do
first) sets it when it is unset, there is no display and mujoco is not loaded yet: ``egl`` when
libEGL is installed (Debian/Ubuntu: ``apt-get install libegl1 libgl1-mesa-dri``; Mesa's
llvmpipe renders on the CPU, a GPU driver's EGL on the GPU), else ``osmesa`` when libOSMesa is
(``apt-get install libosmesa6``). Videos: .mp4 through ``imageio-ffmpeg`` (a bundled ffmpeg),
.gif through Pillow.
"""

from __future__ import annotations

import ctypes.util
import os
import sys


def _headless() -> bool:
    return not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _choose_gl_backend() -> None:
    """Set ``MUJOCO_GL`` for a headless process, before mujoco reads it on import."""
    if "MUJOCO_GL" in os.environ or "mujoco" in sys.modules or not _headless() or sys.platform != "linux":
        return
    for backend, lib in (("egl", "EGL"), ("osmesa", "OSMesa")):
        if ctypes.util.find_library(lib):
            os.environ["MUJOCO_GL"] = backend
            return


_choose_gl_backend()

import mujoco  # noqa: E402  (after the GL backend is chosen)
import numpy as np  # noqa: E402

DEFAULT_CAMERA = "track"  # the MJCF's camera that follows the centre of mass
INSTALL_HINT = (
    "headless rendering needs MUJOCO_GL=egl (apt-get install libegl1 libgl1-mesa-dri) or "
    "MUJOCO_GL=osmesa (apt-get install libosmesa6), set before mujoco is imported"
)


class RenderUnavailable(RuntimeError):
    """No OpenGL context can be made in this process; the message says what to install or set."""


def gl_backend() -> str:
    """The OpenGL backend mujoco loaded: "egl", "osmesa", "glfw", ... (from ``MUJOCO_GL``)."""
    context = getattr(mujoco, "GLContext", None)
    if context is None:
        return "disabled"
    return context.__module__.rsplit(".", 1)[-1]


def make_renderer(model: mujoco.MjModel, width: int = 640, height: int = 360) -> mujoco.Renderer:
    """A ``mujoco.Renderer``; raises RenderUnavailable when no OpenGL context works here."""
    backend = gl_backend()
    if backend in ("glfw", "disabled") and _headless():
        raise RenderUnavailable(
            f"no display and mujoco uses {backend!r} (MUJOCO_GL="
            f"{os.environ.get('MUJOCO_GL', '')!r}): {INSTALL_HINT}"
        )
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except ValueError:  # larger than the MJCF's offscreen buffer: the caller's to fix
        raise
    except Exception as e:  # EGL/OSMesa/GLFW raise assorted types (ImportError, RuntimeError, FatalError)
        raise RenderUnavailable(
            f"cannot create an OpenGL context with {backend!r}: {type(e).__name__}: {e}; {INSTALL_HINT}"
        ) from e


class FrameRenderer:
    """``FrameRenderer(model)(data)`` -> (height, width, 3) uint8 from ``camera``; muscles are
    drawn coloured by activation. Shadows and the floor's reflection are off by default: each
    doubles the time of a frame on a software renderer (Mesa llvmpipe). ``close()`` frees the
    OpenGL context (also on ``with``)."""

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int = 640,
        height: int = 360,
        camera: str = DEFAULT_CAMERA,
        shadows: bool = False,
        reflection: bool = False,
    ):
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            raise ValueError(f"model has no camera {camera!r}")
        self.camera = camera
        self.option = mujoco.MjvOption()
        self.option.flags[mujoco.mjtVisFlag.mjVIS_ACTIVATION] = True
        self._renderer = make_renderer(model, width, height)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = reflection

    def __call__(self, data: mujoco.MjData) -> np.ndarray:
        if self._renderer is None:
            raise RuntimeError("renderer is closed")
        self._renderer.update_scene(data, camera=self.camera, scene_option=self.option)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # at interpreter exit the GL library may be gone
            pass


def open_video(path, fps: float):
    """An imageio writer (``append_data(frame)``, ``close()``) for an .mp4 (H.264) or .gif."""
    import imageio.v2 as imageio

    path = str(path)
    if path.lower().endswith(".mp4"):
        return imageio.get_writer(
            path, format="FFMPEG", fps=fps, codec="libx264", quality=7, macro_block_size=2
        )
    if path.lower().endswith(".gif"):
        return imageio.get_writer(path, format="GIF", mode="I", duration=1000.0 / fps, loop=0)
    raise ValueError(f"video must be .mp4 or .gif, got {path!r}")


class EpisodeVideo:
    """A ``run_episode`` callback that writes a frame at the reset and after every ``every``-th
    control step: ``1 + floor(steps / every)`` frames at ``100 / every`` frames per second."""

    def __init__(
        self,
        model: mujoco.MjModel,
        path,
        every: int = 2,
        width: int = 640,
        height: int = 360,
        camera: str = DEFAULT_CAMERA,
    ):
        if type(every) is not int or every < 1:
            raise ValueError(f"every must be an int >= 1, got {every!r}")
        if str(path).lower().endswith(".mp4") and (width % 2 or height % 2):
            raise ValueError(f"an .mp4's width and height must be even (H.264), got {width}x{height}")
        from l2r_jax.envs.task import CONTROL_DT

        self.every, self.frames, self._calls = every, 0, 0
        self._frame = FrameRenderer(model, width, height, camera)
        try:
            self._writer = open_video(path, fps=1.0 / (CONTROL_DT * every))
        except BaseException:
            self._frame.close()
            raise

    def __call__(self, env) -> None:
        if self._writer is None:
            return
        if self._calls % self.every == 0:
            self._writer.append_data(self._frame(env.data))
            self.frames += 1
        self._calls += 1

    def close(self) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self._frame.close()


def plot_episode(trajectory: dict, path, title: str | None = None) -> None:
    """PNG of a recorded episode (``run_episode(..., record=True)["trajectory"]``): joint angles
    (deg), pelvis height (m) and the 18 muscle activations over time."""
    import matplotlib

    matplotlib.use("Agg")  # no display needed; no-op when already set
    import matplotlib.pyplot as plt

    from l2r_jax.envs.model import LEG_JOINTS
    from l2r_jax.envs.task import FALL_HEIGHT
    from l2r_jax.names import MUSCLE_NAMES

    t, raw, act = trajectory["time"], trajectory["raw_obs"], trajectory["activations"]
    fig, (ax_q, ax_y, ax_a) = plt.subplots(
        3, 1, figsize=(10, 9), sharex=True, gridspec_kw={"height_ratios": [3, 1, 3]}
    )
    for i, name in enumerate(LEG_JOINTS):
        ax_q.plot(t, np.degrees(raw[:, 6 + i]), label=name, ls="-" if name.endswith("_r") else "--")
    ax_q.set_ylabel("joint angle (deg)")
    ax_q.legend(ncol=2, fontsize=8)
    ax_y.plot(t, raw[:, 2], color="k")
    ax_y.axhline(FALL_HEIGHT, color="r", lw=0.8, ls=":")
    ax_y.set_ylabel("pelvis y (m)")
    dt = t[1] - t[0] if len(t) > 1 else 0.01
    image = ax_a.imshow(
        act.T,
        aspect="auto",
        origin="lower",
        vmin=0,
        vmax=1,
        cmap="viridis",
        extent=(t[0] - dt / 2, t[-1] + dt / 2, -0.5, act.shape[1] - 0.5),
        interpolation="nearest",
    )
    ax_a.set_yticks(range(len(MUSCLE_NAMES)), MUSCLE_NAMES, fontsize=7)
    ax_a.set_xlabel("time (s)")
    ax_a.set_ylabel("muscle activation")
    fig.colorbar(image, ax=ax_a, orientation="horizontal", fraction=0.05, pad=0.2)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def probe(width: int = 64, height: int = 48) -> str | None:
    """None when a frame renders in this process, else why not."""
    from l2r_jax.envs import model as mdl

    m = mdl.build(0)
    d = mdl.at_rest(m)
    try:
        with FrameRenderer(m, width, height) as frame:
            image = frame(d)
    except RenderUnavailable as e:
        return str(e)
    if image.shape != (height, width, 3) or not image.any():
        return f"rendered a blank or misshapen frame {image.shape} with {gl_backend()!r}"
    return None


def main() -> int:
    reason = probe()
    if reason is None:
        print(f"rendering works: MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r} ({gl_backend()})")
        return 0
    print(f"rendering unavailable: {reason}")
    return 1


if __name__ == "__main__":
    sys.exit(main())
