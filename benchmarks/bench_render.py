"""Milliseconds per rendered frame (``render_mode="rgb_array"``), kept decorations vs whole draws.

Usage::

    python benchmarks/bench_render.py                  # 640 x 480, 60 frames per mode
    python benchmarks/bench_render.py --frames 200 --width 320 --height 240

Runs on one core. For each environment it records one episode's configurations (random
actions from a fixed seed, a frame every ``--every`` steps) and draws each of them twice, in
one run: with :class:`~tpsm_envs.render.SceneRenderer`'s default, which draws the axes'
ticks, labels, panes and grid once and only the scene's artists per frame (``blit=True``),
and with ``blit=False``, which draws the whole figure every frame, as the environments did
before. It checks that the two give the same pixels (``identical``), times both (median of
``--repeats`` passes, first frame excluded: it draws the kept background), and times
``env.step`` on the same machine so that a frame can be read in steps. Prints a table and
writes ``benchmarks/results/render.json``.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium as gym  # noqa: E402
import matplotlib  # noqa: E402
import numpy as np  # noqa: E402

from tpsm_envs._machine import pin_one_core  # noqa: E402
from tpsm_envs.envs import ENV_IDS  # noqa: E402
from tpsm_envs.render import SceneRenderer  # noqa: E402
from tpsm_envs.stress import _machine  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "render.json"


def _scenes(env_id: str, frames: int, every: int, width: int, height: int, seed: int):
    """The arguments of ``frames`` renderer calls along one seeded episode, and the step time [s]."""
    env = gym.make(env_id, render_mode="rgb_array", width=width, height=height).unwrapped
    env.action_space.seed(seed)
    env.reset(seed=seed)
    env.step(env.action_space.sample())  # warm-up: a compiled engine loads or compiles here
    env.reset(seed=seed)
    calls, steps, step_time = [], 0, 0.0
    while len(calls) < frames:
        action = env.action_space.sample()
        start = time.perf_counter()
        _, _, terminated, truncated, _ = env.step(action)
        step_time += time.perf_counter() - start
        steps += 1
        if steps % every == 0 or terminated or truncated:
            call = env._frame_arguments()  # what env.render() draws
            calls.append({**call, "followed": call["followed"].copy(), "active": list(call["active"])})
        if terminated or truncated:
            env.reset()
    kind, params = env.scenario_name, env._params
    env.close()
    return kind, params, calls, step_time / steps


def _time_frames(kind, params, calls, width, height, blit: bool):
    """(seconds per frame after the first, the frames) of one renderer over the calls."""
    renderer = SceneRenderer(kind, params, width, height, blit=blit)
    images = [renderer.frame(**calls[0])]
    start = time.perf_counter()
    for c in calls[1:]:
        images.append(renderer.frame(**c))
    elapsed = time.perf_counter() - start
    renderer.close()
    return elapsed / (len(calls) - 1), images


def bench(env_id: str, frames: int, every: int, width: int, height: int, repeats: int, seed: int = 0) -> dict:
    """Both renderers on one environment's episode; a JSON-ready dict."""
    kind, params, calls, step_s = _scenes(env_id, frames, every, width, height, seed)
    blit_s, full_s = [], []
    identical = True
    for _ in range(repeats):
        b, b_images = _time_frames(kind, params, calls, width, height, blit=True)
        f, f_images = _time_frames(kind, params, calls, width, height, blit=False)
        blit_s.append(b)
        full_s.append(f)
        identical &= all(np.array_equal(x, y) for x, y in zip(b_images, f_images, strict=True))
    blit_ms, full_ms = 1e3 * statistics.median(blit_s), 1e3 * statistics.median(full_s)
    return {
        "env_id": env_id,
        "width": width,
        "height": height,
        "frames": len(calls),
        "repeats": repeats,
        "identical": bool(identical),
        "blit_ms_per_frame": blit_ms,
        "full_ms_per_frame": full_ms,
        "speedup": full_ms / blit_ms,
        "step_ms": 1e3 * step_s,
        "blit_frame_in_steps": blit_ms / (1e3 * step_s),
        "full_frame_in_steps": full_ms / (1e3 * step_s),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=60, help="frames per renderer and pass")
    parser.add_argument("--every", type=int, default=5, help="environment steps between frames")
    parser.add_argument("--width", type=int, default=640, help="frame width [pixel]")
    parser.add_argument("--height", type=int, default=480, help="frame height [pixel]")
    parser.add_argument("--repeats", type=int, default=3, help="passes (the median is reported)")
    parser.add_argument("--out", type=Path, default=RESULTS, help="JSON output")
    args = parser.parse_args(argv)
    if args.frames < 2 or args.every < 1 or args.repeats < 1:
        parser.error("--frames must be >= 2, --every and --repeats >= 1")
    pinned = pin_one_core()
    load_before = os.getloadavg()
    rows = [bench(e, args.frames, args.every, args.width, args.height, args.repeats) for e in ENV_IDS]
    load_after = os.getloadavg()
    print(
        f"{'environment':32} {'size':>9} {'kept ms':>8} {'whole ms':>9} {'speedup':>8} "
        f"{'step ms':>8} {'kept in steps':>14} {'whole in steps':>15} {'identical':>9}"
    )
    for r in rows:
        print(
            f"{r['env_id']:32} {r['width']:>4}x{r['height']:<4} {r['blit_ms_per_frame']:8.2f} "
            f"{r['full_ms_per_frame']:9.2f} {r['speedup']:8.2f} {r['step_ms']:8.3f} "
            f"{r['blit_frame_in_steps']:14.1f} {r['full_frame_in_steps']:15.1f} {r['identical']!s:>9}"
        )
    print(
        f"'kept': SceneRenderer(blit=True), the default; 'whole': blit=False. Median of {args.repeats} "
        f"passes of {args.frames} frames; load average {load_before} before, {load_after} after"
    )
    out = {
        "results": rows,
        "load_average_before": load_before,
        "load_average_after": load_after,
        "machine": {**_machine(), "matplotlib": matplotlib.__version__, "pinned": pinned},
        "command": " ".join(["python benchmarks/bench_render.py", *(sys.argv[1:] if argv is None else argv)]),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0 if all(r["identical"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
