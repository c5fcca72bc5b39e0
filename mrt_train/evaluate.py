"""``mrt-eval CHECKPOINT``: evaluate a saved policy; ``mrt-train-plot RUN_DIR``: its reward curve.

    mrt-eval runs/checkpoints/gridpath_fast/best.torchrl --episodes 100 --seed 20000
    mrt-eval CHECKPOINT --json                   # the figures as one JSON line
    mrt-train-plot runs/<run name>               # -> <run dir>/reward_curve.png
    mrt-eval --plot runs/<run name>              # the same

The checkpoint's metadata holds the run config; the policy network is rebuilt from it, the env's
signature (id, observation / action shapes, network) is compared, and only the ``policy`` tensors
are read (``mrt_train.archive``: plain tensors + JSON, no unpickling; NaN / inf weights refused). The evaluation is deterministic, on
``--num-envs`` fresh env instances seeded with ``--seed`` (default: the run's held-out eval seed
``experiment.seed + 10000``), and prints the thesis figures: mean / max / min episode reward,
success rate, distance error (PathFollow / PointFollow), the optimality gap to A* (GridPath) and
the formation line errors (ippo / mappo checkpoints on the formation: team return, line errors).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from mrt_train.checkpointing import CheckpointCorrupt, CheckpointMismatch, load_components, read_metadata, run_signature
from mrt_train.config import MARL_ALGORITHMS, ConfigError, from_dict

ROWS = [  # (key, label, unit)
    ("episodes", "episodes", ""), ("reward_mean", "mean episode reward", ""), ("reward_max", "max episode reward", ""),
    ("reward_min", "min episode reward", ""), ("reward_std", "std episode reward", ""),
    ("success_rate", "success rate", ""), ("length_mean", "mean episode length", "steps"),
    ("distance_error_mean_mm", "mean distance error", "mm"), ("distance_error_max_mm", "max distance error", "mm"),
    ("distance_error_min_mm", "min distance error", "mm"),
    ("final_distance_error_mean_mm", "mean final distance error", "mm"),
    ("optimal_return_mean", "mean A* return", ""), ("optimality_gap", "optimality gap R* - R", ""),
    ("optimal_rate", "episodes as good as A*", ""),
    ("line_error_mean_mm", "mean formation line error", "mm"), ("line_error_max_mm", "max formation line error", "mm"),
    ("line_error_min_mm", "min formation line error", "mm"),
]


def build_policy(cfg, env):
    """The deterministic policy module of ``cfg.experiment.algorithm``, untrained, for ``env``."""
    alg = cfg.experiment.algorithm
    if alg in MARL_ALGORITHMS:
        from mrt_train.marl import make_marl_ppo

        return make_marl_ppo(cfg, env).policy
    if alg == "dqn":
        from mrt_train.algorithms.dqn import make_dqn as make
    elif alg == "ppo":
        from mrt_train.algorithms.ppo import make_ppo as make
    elif alg == "ddpg":
        from mrt_train.algorithms.ddpg import make_ddpg as make
    else:
        from mrt_train.algorithms.sac import make_sac as make
    return make(cfg, env).policy


def checkpoint_config(path: str | Path, meta: dict[str, Any]) -> Any:
    """The validated run config stored in a checkpoint's metadata (``env.id`` among the project's
    ids, every key known) - checked before anything is built from it."""
    if not isinstance(meta.get("config"), dict):
        raise CheckpointMismatch(f"{path}: no run config in the checkpoint metadata (not written by mrt_train?)")
    try:
        return from_dict(meta["config"])
    except ConfigError as err:
        raise CheckpointMismatch(f"{path}: its run config does not validate ({err})") from err


def evaluate_checkpoint(path: str | Path, episodes: int = 100, seed: int | None = None,
                        num_envs: int | None = None) -> dict[str, Any]:
    """Loads ``path`` safely and returns the thesis figures of ``episodes`` deterministic episodes."""
    from mrt_train.common import EVAL_SEED_OFFSET, make_env, setup
    from mrt_train.runner import evaluate_figures

    meta = read_metadata(path)
    cfg = checkpoint_config(path, meta)
    setup(cfg)
    seed = cfg.experiment.seed + EVAL_SEED_OFFSET if seed is None else seed
    marl = cfg.experiment.algorithm in MARL_ALGORITHMS
    if marl:
        from mrt_train.marl import formation_figures as evaluate_fn, make_formation_env as env_factory
    else:
        evaluate_fn, env_factory = evaluate_figures, make_env
    try:  # the config came from the file: an env or network it cannot build is the file's fault
        env = env_factory(cfg.env, seed, num_envs=num_envs or max(cfg.logger.eval_num_envs, 1))
        policy = build_policy(cfg, env)
    except (ValueError, TypeError, KeyError) as err:
        raise CheckpointMismatch(f"{path}: its run config does not build an env and policy "
                                 f"({type(err).__name__}: {err})") from err
    load_components(path, {"policy": policy}, run_signature(cfg, env))
    figures = evaluate_fn(policy, env, episodes)
    figures.update(env_id=cfg.env.id, experiment=cfg.experiment.name, checkpoint_frames=meta.get("frames"),
                   seed=seed)
    return figures


def format_table(figures: dict[str, Any]) -> str:
    lines = [f"{figures.get('experiment')} on {figures.get('env_id')} (checkpoint at {figures.get('checkpoint_frames')} "
             f"frames, eval seed {figures.get('seed')})", f"{'metric':<28}{'value':>14}  unit", "-" * 48]
    for key, label, unit in ROWS:
        if key in figures:
            v = figures[key]
            lines.append(f"{label:<28}{v:>14.4g}  {unit}" if isinstance(v, float) else f"{label:<28}{v:>14}  {unit}")
    return "\n".join(lines)


def _read_csv(path: Path) -> np.ndarray:
    rows = [line.split(",") for line in path.read_text().splitlines() if line.strip()]
    return np.array([[float(a), float(b)] for a, b in rows]) if rows else np.zeros((0, 2))


def plot_run(run_dir: str | Path, out: str | Path | None = None, window: int = 100) -> Path:
    """Reward curve of a run's CSV log (thesis figs 4.1-4.39): the raw episode rewards faint, their
    moving average over ``window`` episodes bold, the best moving average marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    files = sorted(run_dir.rglob("scalars/train/episode_reward.csv"))
    if not files:
        raise FileNotFoundError(f"{run_dir}: no scalars/train/episode_reward.csv below it (was logger.backend=csv?)")
    rewards = _read_csv(files[-1])[:, 1]
    if len(rewards) == 0:
        raise ValueError(f"{files[-1]}: no finished training episode logged")
    episodes = np.arange(1, len(rewards) + 1)
    kernel = np.ones(min(window, len(rewards)))
    ma = np.convolve(rewards, kernel, "full")[: len(rewards)] / np.minimum(episodes, len(kernel))
    best = int(np.argmax(ma[len(kernel) - 1:])) + len(kernel) - 1
    fig, ax = plt.subplots(figsize=(8, 4.5))
    ax.plot(episodes, rewards, color="tab:blue", alpha=0.25, linewidth=0.8, label="episode reward")
    ax.plot(episodes, ma, color="tab:blue", linewidth=2.0, label=f"moving average ({len(kernel)} episodes)")
    ax.plot(episodes[best], ma[best], "r*", markersize=14, label=f"best: {ma[best]:.2f} at episode {episodes[best]}")
    ax.set_xlabel("Episode")
    ax.set_ylabel("Reward")
    ax.set_title(files[-1].parents[2].name)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    out = Path(out) if out else files[-1].parents[2] / "reward_curve.png"
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mrt-eval", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", nargs="?", help="a checkpoint-*.torchrl or best.torchrl file")
    parser.add_argument("--episodes", type=int, default=100, help="deterministic episodes (thesis: 100)")
    parser.add_argument("--seed", type=int, default=None, help="eval env seed (default: the run's seed + 10000)")
    parser.add_argument("--num-envs", type=int, default=None, help="batched eval envs (default: logger.eval_num_envs)")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON line instead of a table")
    parser.add_argument("--plot", metavar="RUN_DIR", help="write the reward curve PNG of a run's CSV log instead")
    args = parser.parse_args(argv)
    if args.plot:
        print(plot_run(args.plot))
        return 0
    if not args.checkpoint:
        parser.error("give a CHECKPOINT (or --plot RUN_DIR)")
    try:
        figures = evaluate_checkpoint(args.checkpoint, args.episodes, args.seed, args.num_envs)
    except (CheckpointCorrupt, CheckpointMismatch, ConfigError) as err:
        print(f"mrt-eval: {err}", file=sys.stderr)
        return 2
    print(json.dumps(figures) if args.json else format_table(figures))
    return 0


def plot_main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="mrt-train-plot", description="Moving-average reward curve of a run.")
    parser.add_argument("run_dir", help="a run folder (logger.log_dir/<run name>) or any folder above it")
    parser.add_argument("--out", default=None, help="PNG path (default: <run dir>/reward_curve.png)")
    parser.add_argument("--window", type=int, default=100, help="moving-average window [episodes] (thesis: 100)")
    args = parser.parse_args(argv)
    print(plot_run(args.run_dir, args.out, args.window))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
