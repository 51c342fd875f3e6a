"""Redraw the environment frames of the README and docs/envs.md.

    python docs/images/redraw.py

Each image is the environment's ``render()`` (``render_mode="rgb_array"``, 640 x 480)
after the neutral action (speed +1, zero offsets: the paper's controller) from the
default start, at the instant of its caption: 4.0 s (planar) and 2.8 s (PUMA). The PNG
records the joint positions it shows (``q``) and the matplotlib that drew it
(``Software``): ``tests/test_render_content.py`` checks the first against a fresh run,
and where the version is the same, the frame pixel by pixel (a review found the planar
image drawn before a level-1 change).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: File name -> (environment id, time of the frame [s]).
IMAGES = {
    "planar_bar_carry_v0.png": ("tpsm_envs/PlanarBarCarry-v0", 4.0),
    "puma_bar_carry_v0.png": ("tpsm_envs/PumaBarCarry-v0", 2.8),
}


def frame(env_id: str, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The neutral episode at time ``t`` [s].

    Returns:
        The frame, uint8 shape (480, 640, 3), and the joint positions q it shows,
        shape (n,) [rad].
    """
    import gymnasium as gym

    import tpsm_envs  # noqa: F401  (registration)

    env = gym.make(env_id, render_mode="rgb_array")
    try:
        env.reset(seed=0)
        action = np.zeros(env.action_space.shape, dtype=np.float32)
        action[0] = 1.0  # full speed; zero offsets
        engine = env.unwrapped.engine
        for _ in range(round(t / env.unwrapped.dt)):
            env.step(action)
        assert abs(engine.t - t) < 1e-6, (engine.t, t)
        return env.render(), np.array(engine.q, dtype=float)
    finally:
        env.close()


def software() -> str:
    """The ``Software`` text the images carry: the matplotlib that drew them."""
    import matplotlib

    return f"matplotlib {matplotlib.__version__}"


def main() -> None:
    from PIL import Image, PngImagePlugin

    here = Path(__file__).resolve().parent
    for name, (env_id, t) in IMAGES.items():
        image, q = frame(env_id, t)
        info = PngImagePlugin.PngInfo()
        info.add_text("Software", software())
        info.add_text("q", " ".join(repr(float(x)) for x in q))  # what the image shows, any matplotlib
        Image.fromarray(image).save(here / name, pnginfo=info, optimize=True)
        print(f"wrote {here / name}")


if __name__ == "__main__":
    main()
