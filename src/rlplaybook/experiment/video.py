"""`rlplaybook eval RUN --video [DIR]`: greedy episodes of a trained agent as MP4 files.

The episodes run through `evaluation.evaluate` itself, on one env built like the run's
evaluation env (env_kwargs, frame stack, env sources, the extensions' evaluation wrappers)
plus `render_mode="rgb_array"`, seeded with the run's evaluation seed: the first video is
the first evaluation episode. gymnasium's `RecordVideo` wraps that env and writes one file
per episode through moviepy (whose imageio-ffmpeg wheel carries its own ffmpeg binary):
`DIR/<algo>-<env>-step<steps>-episode-<i>.mp4`, DIR defaulting to `RUN_DIR/videos/`, where
`rlplaybook report` looks for the newest one to embed. Needs the `video` extra (moviepy,
and pygame, which draws the classic-control and Box2D envs).
"""

from __future__ import annotations

import importlib.util
import os
import warnings
from typing import Any

VIDEO_DIR = "videos"  # under the run directory; the report embeds the newest video there


def record_videos(run_dir: str, out_dir: str | None = None, episodes: int = 1,
                  checkpoint: str | None = None, env: Any = None,
                  deterministic: bool | None = None) -> dict[str, Any]:
    """Record `episodes` evaluation episodes of the run's agent, greedy or sampled as
    `deterministic` says (None: the run's `eval_deterministic`); returns the files written
    and the recorded episodes' returns (`video/...`)."""
    import gymnasium as gym

    from rlplaybook.core.errors import ConfigError, EnvError
    from rlplaybook.envs.make import make_env
    from rlplaybook.envs.sources import env_options
    from rlplaybook.experiment.evaluation import eval_seed, evaluate
    from rlplaybook.experiment.guards import safe_name
    from rlplaybook.experiment.run import env_wrap, load_run

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ConfigError(f"--video-episodes must be a whole number >= 1, got {episodes!r}")
    if importlib.util.find_spec("moviepy") is None:
        raise ConfigError("--video writes MP4 through moviepy, which is not installed: "
                          "pip install 'rlplaybook[video]'")
    # pygame.init() opens an audio device too; on a headless machine SDL then prints
    # "XDG_RUNTIME_DIR is invalid" for nothing. No sound is ever played.
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    spec, agent, ckpt = load_run(run_dir, checkpoint, env)
    trainer = spec.trainer
    options = env_options(trainer)
    probe = make_env(spec.env, **options)
    try:
        modes = list(probe.metadata.get("render_modes") or [])
    finally:
        probe.close()
    if "rgb_array" not in modes:
        raise EnvError(f"env {spec.env!r} cannot render rgb_array frames (its render_modes: "
                       f"{', '.join(map(str, modes)) or 'none'}), so --video has nothing to record")

    out_dir = out_dir or os.path.join(run_dir, VIDEO_DIR)
    os.makedirs(out_dir, exist_ok=True)
    prefix = safe_name(f"{spec.algo}-{spec.env}-step{int(ckpt['steps'])}", fill="-")
    extension_wrap = env_wrap(spec, False)

    def wrap(env: Any, index: int) -> Any:
        if extension_wrap is not None:
            env = extension_wrap(env, index)
        return gym.wrappers.RecordVideo(env, out_dir, episode_trigger=lambda i: i < episodes,
                                       name_prefix=prefix, disable_logger=True)

    options["env_kwargs"] = {**options["env_kwargs"], "render_mode": "rgb_array"}
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Overwriting existing videos.*")
        try:
            result = evaluate(agent, spec.env, episodes, seed=eval_seed(trainer.seed), max_parallel=1,
                              wrap=wrap, prefix="video", deterministic=(
                                  trainer.eval_deterministic if deterministic is None else deterministic),
                              **options)
        except gym.error.DependencyNotInstalled as exc:  # e.g. pygame, drawn at the first frame
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise EnvError(f"env {spec.env!r} cannot render frames here: {first} "
                           "(pip install 'rlplaybook[video]')") from None
    files = [os.path.join(out_dir, f"{prefix}-episode-{i}.mp4") for i in range(episodes)]
    missing = [f for f in files if not os.path.isfile(f) or not os.path.getsize(f)]
    if missing:
        raise EnvError(f"--video: {len(missing)} of {episodes} videos were not written "
                       f"(first: {missing[0]}); the env rendered no frames")
    return {"video/files": files, **result}


def latest_video(run_dir: str) -> str | None:
    """The most recently written MP4 under RUN_DIR/videos/, or None."""
    folder = os.path.join(run_dir, VIDEO_DIR)
    if not os.path.isdir(folder):
        return None
    found = [os.path.join(folder, f) for f in os.listdir(folder) if f.lower().endswith(".mp4")]
    found = [f for f in found if os.path.isfile(f) and os.path.getsize(f)]
    return max(found, key=lambda f: (os.path.getmtime(f), f)) if found else None
