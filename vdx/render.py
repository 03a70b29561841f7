"""`python -m vdx.render RUN_DIR [--out FILE] [--seed-index I] [--fps F]`

Restores the latest checkpoint of RUN_DIR (only the learner, never the replay buffer), rolls out
the deterministic policy mu(s) of seed I (default 0) for one episode -- the first evaluation
episode of that seed at the checkpoint's step, same reset key -- and writes its frames from
`env.render(state)`: FILE.mp4 is a video (needs imageio's ffmpeg plugin, the `video` extra:
pip install -e '.[video]'; small frames are enlarged), FILE.png an image strip of the frames.
Default FILE: RUN_DIR/render_step<step>.mp4 when the plugin is installed and the env is not the
cliff walk, otherwise RUN_DIR/render_step<step>.png. Prints the path and the episode's return
and success. Exit status 2 (one line, before anything is restored) when the run, its
checkpoint or the env's renderer is missing, FILE is neither .mp4 nor .png, or FILE is .mp4
and imageio-ffmpeg is not installed.
MuJoCo envs render headless through MUJOCO_GL (default here: egl; osmesa also works on CPUs).
"""

from __future__ import annotations

import importlib.util
import os
import sys

import jax
import numpy as np

from vdx import checks, console, loop, train

STRIP_ENVS = ("CliffWalk",)


class RenderError(RuntimeError):
    pass


def rollout(config, step: int, policy, env, seed_index: int = 0, num_seeds: int | None = None,
            max_steps: int | None = None):
    """Frames (list of HxWx3 uint8) and (return, success_any, success_final) of one episode of
    `policy(obs, goal) -> action` (e.g. `vdx.train.seed_policy`)."""
    keys = loop.eval_keys(config, step, num_seeds or config.num_seeds)
    reset_key = jax.random.split(keys[seed_index], config.eval_episodes)[0]
    state = jax.jit(env.reset)(reset_key)

    @jax.jit
    def act_and_step(s):
        return env.step(s, policy(s.obs, s.desired_goal))

    frames = [np.asarray(env.render(state))]
    ret, reached, final = 0.0, 0.0, 0.0
    for _ in range(env.episode_length if max_steps is None else min(max_steps, env.episode_length)):
        state = act_and_step(state)
        frames.append(np.asarray(env.render(state)))
        ret += float(state.reward)
        if env.goal_size:
            reached = max(reached, float(state.success))
            final = float(state.success)
        if float(state.done) > 0:
            break
    return frames, (ret, reached, final)


def image_strip(frames: list[np.ndarray], columns: int = 10, gap: int = 2) -> np.ndarray:
    """The frames left to right, `columns` per row, separated by white gaps."""
    frames = [np.asarray(f, np.uint8) for f in frames]
    h, w = max(f.shape[0] for f in frames), max(f.shape[1] for f in frames)
    columns = max(1, min(columns, len(frames)))
    rows = -(-len(frames) // columns)
    out = np.full((rows * h + (rows - 1) * gap, columns * w + (columns - 1) * gap, 3), 255,
                  np.uint8)
    for i, f in enumerate(frames):
        r, c = divmod(i, columns)
        out[r * (h + gap):r * (h + gap) + f.shape[0], c * (w + gap):c * (w + gap) + f.shape[1]] = \
            f[..., :3]
    return out


def write_png(path: str, image: np.ndarray) -> None:
    try:
        from PIL import Image
        Image.fromarray(image).save(path)
    except ImportError:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.image
        matplotlib.image.imsave(path, image)


def can_write_mp4() -> bool:
    return (importlib.util.find_spec("imageio") is not None
            and importlib.util.find_spec("imageio_ffmpeg") is not None)


VIDEO_MIN_WIDTH = 320  # frames narrower than this are enlarged (nearest) in a video


def video_frames(frames: list[np.ndarray]) -> list[np.ndarray]:
    """RGB uint8 frames for an H.264 video: enlarged by an integer factor to at least
    VIDEO_MIN_WIDTH wide, padded to even sizes (yuv420p)."""
    frames = [np.asarray(f, np.uint8)[..., :3] for f in frames]
    scale = max(1, -(-VIDEO_MIN_WIDTH // frames[0].shape[1]))
    out = []
    for f in frames:
        if scale > 1:
            f = np.repeat(np.repeat(f, scale, axis=0), scale, axis=1)
        pad = ((0, f.shape[0] % 2), (0, f.shape[1] % 2), (0, 0))
        out.append(np.pad(f, pad, mode="edge") if any(p[1] for p in pad) else f)
    return out


def output_kind(out: str | None) -> str | None:
    """'mp4' or 'png' for FILE (None: the default); RenderError for anything else, or for an
    .mp4 without imageio-ffmpeg."""
    if out is None:
        return None
    ext = os.path.splitext(out)[1].lower()
    if ext == ".mp4":
        if not can_write_mp4():
            raise RenderError(f"--out {out}: an mp4 needs the imageio-ffmpeg package, which is not "
                              f"installed (pip install -e '.[video]'); accepted: install it, or "
                              f"--out {os.path.splitext(out)[0]}.png for an image strip")
        return "mp4"
    if ext == ".png":
        return "png"
    raise RenderError(f"--out {out}: accepted: a file name ending in .mp4 (a video) or .png (an "
                      f"image strip)")


def render_run(run_dir: str, out: str | None = None, seed_index: int = 0, fps: int = 25,
               log=print, max_steps: int | None = None) -> str:
    kind = output_kind(out)

    try:
        config = loop.read_run_config(run_dir)
    except checks.RunError as e:
        raise RenderError(f"{run_dir}: {e}") from None
    if not 0 <= seed_index < config.num_seeds:
        raise RenderError(f"--seed-index={seed_index} is invalid: accepted: 0 .. "
                          f"{config.num_seeds - 1} (the run has {config.num_seeds} seeds)")
    try:
        env = checks.make_env(config)
    except checks.RunError as e:
        raise RenderError(str(e)) from None
    try:  # fail before restoring anything if the env has no renderer
        env.render(jax.jit(env.reset)(jax.random.key(0)))
    except NotImplementedError as e:
        raise RenderError(f"env {config.env_name!r} cannot render ({e}); accepted: an env with "
                          f"render(state), e.g. CliffWalk or the MJX envs") from None
    except RuntimeError as e:  # e.g. no OpenGL context for mujoco.Renderer
        raise RenderError(f"env {config.env_name!r} failed to render: "
                          f"{str(e).splitlines()[0] if str(e) else type(e).__name__} "
                          f"(MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r})") from None
    try:
        trainer, state, step = loop.restore_run(run_dir, config, env, log=log)
    except checks.RunError as e:
        raise RenderError(f"{run_dir}: {e}") from None
    policy = train.seed_policy(trainer, state, seed_index)
    frames, (ret, reached, final) = rollout(config, step, policy, env, seed_index,
                                            max_steps=max_steps)

    if kind is None:
        kind = "png" if config.env_name in STRIP_ENVS or not can_write_mp4() else "mp4"
        if kind == "png" and config.env_name not in STRIP_ENVS:
            log("imageio-ffmpeg is not installed (pip install -e '.[video]' for an mp4): "
                "writing a PNG strip")
        out = os.path.join(run_dir, f"render_step{step}.{kind}")
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    if kind == "png":
        write_png(out, image_strip(frames))
    else:
        import imageio
        with imageio.get_writer(out, fps=fps, macro_block_size=1) as writer:
            for frame in video_frames(frames):
                writer.append_data(frame)
    summary = f"return {ret:.3g}"
    if env.goal_size:
        summary += f", success_any {reached:.0f}, success_final {final:.0f}"
    log(f"seed {seed_index} at step {step}: {len(frames) - 1} steps, {summary}")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = console.ArgumentParser(prog="python -m vdx.render",
                                    description=__doc__.split("\n\n")[1])
    parser.add_argument("run_dir", metavar="RUN_DIR")
    parser.add_argument("--out", default=None, help="output .mp4 or .png")
    parser.add_argument("--seed-index", type=int, default=0)
    parser.add_argument("--fps", type=int, default=25)
    parser.add_argument("--max-steps", type=int, default=None,
                        help="render at most this many steps of the episode (default: all)")
    args = parser.parse_args(argv)
    if args.max_steps is not None and args.max_steps < 1:
        parser.error(f"--max-steps={args.max_steps} is invalid: accepted: an integer >= 1")
    # headless MuJoCo rendering: EGL (NVIDIA on a GPU machine, Mesa's software EGL on a CPU one);
    # must be chosen before mujoco is imported; MUJOCO_GL=osmesa overrides it.
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        out = render_run(args.run_dir, args.out, args.seed_index, args.fps,
                         max_steps=args.max_steps)
    except RenderError as e:
        print(f"vdx.render: error: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
