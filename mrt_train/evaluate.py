"""``mrt-eval CHECKPOINT``: evaluate a saved policy; ``mrt-train-plot RUN_DIR``: its reward curve.

    mrt-eval runs/checkpoints/gridpath_fast/best.torchrl --episodes 100 --seed 20000
    mrt-eval CHECKPOINT --env disturbance=true   # another variant of the task (env keyword arguments)
    mrt-eval CHECKPOINT --seeds 1,2,3 --episodes 20   # 20 episodes on envs seeded 1, 2 and 3 each
    mrt-eval CHECKPOINT --json                   # the figures as one JSON line
    mrt-train-plot runs/<run name>               # -> <run dir>/reward_curve.png
    mrt-eval --plot runs/<run name>              # the same

The checkpoint's metadata holds the run config; the policy network is rebuilt from it, the env's
signature (id, observation / action shapes, network) is compared, and only the ``policy`` tensors
are read (``mrt_train.archive``: plain tensors + JSON, no unpickling; NaN / inf weights refused). The evaluation is deterministic, on
``--num-envs`` fresh env instances seeded with ``--seed`` (default: the run's held-out eval seed
``experiment.seed + 10000``), and prints the thesis figures: mean / max / min episode reward,
success rate, distance error (PathFollow / PointFollow), the optimality gap to A* (GridPath) and
the formation line errors (ippo / mappo checkpoints on the formation: team return, line errors),
with 95 % intervals (bootstrap of the mean reward, Wilson for the success rate).

``--env KEY=VALUE`` (repeatable) overrides a keyword argument of the run's env (``env.kwargs``:
``disturbance=true``, ``max_steps=600``, ``obs_mode=...``; values are YAML), so a policy trained
on one variant is evaluated on another; a change of the observation or action shape is refused
by the signature check. ``--seeds S1,S2,...`` evaluates ``--episodes`` episodes on fresh envs of
each seed (figures over all of them, plus ``per_seed``). A progress bar counts the episodes on
stderr (``--no-progress`` hides it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from mrt_train.checkpointing import CheckpointCorrupt, CheckpointMismatch, load_components, read_metadata, run_signature
from mrt_train.config import DECODING_HELP, DECODINGS, MARL_ALGORITHMS, ConfigError, from_dict

ROWS = [  # (key, label, unit)
    ("episodes", "episodes", ""), ("reward_mean", "mean episode reward", ""), ("reward_max", "max episode reward", ""),
    ("reward_min", "min episode reward", ""), ("reward_std", "std episode reward", ""),
    ("success_rate", "success rate", ""), ("length_mean", "mean episode length", "steps"),
    ("tracking_error_mean_mm", "mean tracking error (to the reference)", "mm"),
    ("tracking_error_episode_max_mm", "mean per-episode max tracking error", "mm"),
    ("tracking_error_worst_mm", "worst tracking error", "mm"),
    ("distance_error_mean_mm", "mean distance error (PathFollow: to the current waypoint)", "mm"),
    ("distance_error_max_mm", "max distance error", "mm"),
    ("distance_error_min_mm", "min distance error", "mm"),
    ("final_distance_error_mean_mm", "mean final distance error", "mm"),
    ("optimal_return_mean", "mean A* return", ""), ("optimality_gap", "optimality gap R* - R", ""),
    ("optimal_rate", "episodes as good as A*", ""),
    ("line_error_mean_mm", "mean formation line error", "mm"), ("line_error_max_mm", "max formation line error", "mm"),
    ("line_error_min_mm", "min formation line error", "mm"),
    ("reward_ci_low", "mean reward, 95 % low", ""), ("reward_ci_high", "mean reward, 95 % high", ""),
    ("success_ci_low", "success rate, 95 % low", ""), ("success_ci_high", "success rate, 95 % high", ""),
]


def build_policy(cfg, env):
    """The deterministic policy module of ``cfg.experiment.algorithm``, untrained, for ``env``."""
    alg = cfg.experiment.algorithm
    if alg in MARL_ALGORITHMS:
        from mrt_train.marl import make_marl_ppo

        return make_marl_ppo(cfg, env).policy
    if alg == "dqn" and int(cfg.network.get("ensemble", 1)) > 1:
        from mrt_train.ensemble import make_ensemble

        return make_ensemble(cfg, env)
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


def parse_env_overrides(items: list[str] | None) -> dict[str, Any]:
    """``["disturbance=true", "max_steps=600"]`` -> ``{"disturbance": True, "max_steps": 600}`` (YAML values)."""
    import yaml

    out: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--env: expected KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError as err:
            raise ConfigError(f"--env {key.strip()}: not a YAML value ({err})") from err
    return out


def evaluate_checkpoint(path: str | Path, episodes: int = 100, seed: int | None = None,
                        num_envs: int | None = None, env_kwargs: dict[str, Any] | None = None,
                        seeds: list[int] | None = None, progress: bool = False,
                        decoding: str = "greedy") -> dict[str, Any]:
    """Loads ``path`` safely and returns the thesis figures of ``episodes`` deterministic episodes
    on envs seeded ``seed`` (default: the run's held-out eval seed), or of ``episodes`` episodes
    for each of ``seeds``; ``env_kwargs`` override the run's ``env.kwargs`` (another variant of
    the task). ``progress``: a tqdm bar of the episodes on stderr. ``decoding``: how a GridPath
    Q-policy's actions are chosen (``mrt_train.decoding``: "greedy" argmax Q, or "loop_free");
    ValueError for "loop_free" on any other policy or env."""
    from mrt_train.decoding import decode
    from mrt_train.common import EVAL_SEED_OFFSET, evaluate_episodes, make_env, setup, summarize_episodes

    meta = read_metadata(path)
    cfg = checkpoint_config(path, meta)
    setup(cfg)
    if env_kwargs:
        for key, value in env_kwargs.items():
            cfg.env.kwargs[key] = value
    seeds = list(seeds) if seeds else [cfg.experiment.seed + EVAL_SEED_OFFSET if seed is None else seed]
    marl = cfg.experiment.algorithm in MARL_ALGORITHMS
    if marl:
        from mrt_train.formation import formation_figures as evaluate_fn, make_formation_env as env_factory
    else:
        evaluate_fn, env_factory = None, make_env
    n_envs = num_envs or max(cfg.logger.eval_num_envs, 1)

    variant = f" with --env {env_kwargs}" if env_kwargs else ""

    def build_env(env_seed: int) -> Any:
        try:  # the config came from the file: an env or network it cannot build is the file's fault
            return env_factory(cfg.env, env_seed, num_envs=n_envs, evaluation=True)
        except (ValueError, TypeError, KeyError, RuntimeError) as err:  # RuntimeError: a transform's shape
            raise CheckpointMismatch(f"{path}: its run config{variant} does not build an env "
                                     f"({type(err).__name__}: {err})") from err

    env = build_env(seeds[0])
    try:
        policy = build_policy(cfg, env)
    except (ValueError, TypeError, KeyError, RuntimeError) as err:
        raise CheckpointMismatch(f"{path}: its run config{variant} does not build a policy "
                                 f"({type(err).__name__}: {err})") from err
    load_components(path, {"policy": policy}, run_signature(cfg, env))  # before any output: a bad file says so alone
    if marl and decoding != "greedy":
        raise ValueError(f"--decoding {decoding}: applies to GridPath Q-policies; {path} is a formation policy")
    decoded = decode(policy, env, decoding)  # refuses a decoding the policy or env cannot take, before the bar
    bar = None  # opened once the policy has loaded: a refused file prints its one error line only
    per_seed: dict[str, Any] = {}
    all_episodes: list[dict[str, float]] = []
    for i, s in enumerate(seeds):
        if i > 0:
            env = build_env(s)
            decoded = decode(policy, env, decoding)
        if progress and bar is None:
            from tqdm.auto import tqdm

            bar = tqdm(total=episodes * len(seeds), unit="episode", desc=Path(path).name, file=sys.stderr,
                       dynamic_ncols=True)
        if marl:
            figures = evaluate_fn(policy, env, episodes)
            if bar is not None:
                bar.update(episodes)
        else:
            eps = evaluate_episodes(decoded, env, episodes,
                                    on_episode=bar.update if bar is not None else None)
            all_episodes += eps
            figures = summarize_episodes(eps)
        per_seed[str(s)] = figures
        env.close()
    if bar is not None:
        bar.close()
    if len(seeds) == 1:
        figures = per_seed[str(seeds[0])]
    elif marl:  # the formation's figures do not pool: their per-seed means and the per_seed table
        figures = {k: float(np.mean([f[k] for f in per_seed.values()])) for k in per_seed[str(seeds[0])]
                   if isinstance(per_seed[str(seeds[0])][k], (int, float))}
        figures["per_seed"] = per_seed
    else:
        figures = {**summarize_episodes(all_episodes),
                   "per_seed": {k: {"episodes": f["episodes"], "reward_mean": f.get("reward_mean")}
                                for k, f in per_seed.items()}}
    figures.update(env_id=cfg.env.id, experiment=cfg.experiment.name, checkpoint_frames=meta.get("frames"),
                   seed=seeds[0] if len(seeds) == 1 else seeds,
                   env_kwargs=OmegaConf.to_container(cfg.env.kwargs, resolve=True))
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
    parser.add_argument("--seeds", default=None, help="comma-separated eval env seeds, --episodes on each")
    parser.add_argument("--env", action="append", default=[], metavar="KEY=VALUE",
                        help="override an env keyword argument (repeatable): another variant of the task")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--num-envs", type=int, default=None, help="batched eval envs (default: logger.eval_num_envs)")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON line instead of a table")
    parser.add_argument("--decoding", choices=DECODINGS, default="greedy", help=DECODING_HELP)
    parser.add_argument("--plot", metavar="RUN_DIR", help="write the reward curve PNG of a run's CSV log instead")
    args = parser.parse_args(argv)
    if args.plot:
        try:
            print(plot_run(args.plot))
        except (FileNotFoundError, ValueError) as err:
            print(f"mrt-eval: {err}", file=sys.stderr)
            return 2
        return 0
    if not args.checkpoint:
        parser.error("give a CHECKPOINT (or --plot RUN_DIR)")
    seeds = None
    if args.seeds is not None:
        try:
            seeds = [int(t) for t in args.seeds.split(",") if t.strip()]
        except ValueError:
            parser.error(f"--seeds: integers separated by commas, got {args.seeds!r}")
        if not seeds or args.seed is not None:
            parser.error("--seeds: give at least one seed, and not together with --seed")
    try:
        figures = evaluate_checkpoint(args.checkpoint, args.episodes, args.seed, args.num_envs,
                                      env_kwargs=parse_env_overrides(args.env), seeds=seeds,
                                      progress=not args.no_progress, decoding=args.decoding)
    except (CheckpointCorrupt, CheckpointMismatch, ConfigError, ValueError) as err:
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
    try:
        print(plot_run(args.run_dir, args.out, args.window))
    except (FileNotFoundError, ValueError) as err:
        print(f"mrt-train-plot: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
