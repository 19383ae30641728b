"""Offscreen clips of recorded robots: qpos of world i copied into a classic ``mujoco.MjData`` of the env's
compiled model (``env.mjm``), ``mj_forward``, ``mujoco.Renderer``, written with imageio.

MuJoCo picks its GL backend when ``mujoco`` is first imported, so the CLI sets ``MUJOCO_GL=egl`` (when unset)
before importing anything that imports mujoco.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def require_imageio():
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401
    except ImportError as e:
        raise ImportError("--video needs imageio and imageio-ffmpeg: pip install 'faultloco[video]'") from e
    return imageio


def render_clip(mjm, qpos: np.ndarray, path: str | Path, fps: float, width: int = 480, height: int = 360) -> Path:
    """Render ``qpos [T, nq]`` with a camera following the base; write an mp4."""
    import mujoco

    imageio = require_imageio()
    data = mujoco.MjData(mjm)
    cam = mujoco.MjvCamera()
    cam.distance, cam.azimuth, cam.elevation = 1.6, 135.0, -20.0
    renderer = mujoco.Renderer(mjm, height, width)
    path = Path(path)
    try:
        with imageio.get_writer(path, fps=fps, codec="libx264", macro_block_size=1) as writer:
            for q in qpos:
                data.qpos[:] = q
                mujoco.mj_forward(mjm, data)
                cam.lookat[:] = data.qpos[:3]
                renderer.update_scene(data, camera=cam)
                writer.append_data(renderer.render())
    finally:
        renderer.close()
    return path
