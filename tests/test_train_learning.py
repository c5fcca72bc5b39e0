"""Learning tests on the project's own envs: each trainer, on a budget that fits CI (one torch
thread, a fixed seed), must beat its baseline by a margin. Every bound was sized on a measured
run, quoted beside it (2-core AMD EPYC shared with other jobs); MAPPO's test is in
tests/test_train_marl.py."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type

from mrt_train.algorithms.ddpg import train_ddpg
from mrt_train.algorithms.dqn import make_dqn, train_dqn
from mrt_train.algorithms.ppo import train_ppo
from mrt_train.algorithms.sac import train_sac
from mrt_train.common import make_env, make_replay_buffer, setup
from mrt_train.config import from_dict, load_config
from mrt_train.train import train
from mrt_train.marl import ConstantPolicy, PerRobotPolicy, RandomPolicy, evaluate_formation, formation_env_for

QUIET = ["logger.backend=''", "checkpoint.dir=''", "logger.eval_interval_frames=0"]
EVAL8 = ["logger.eval_episodes=8", "logger.eval_num_envs=8"]  # one deterministic episode on each of 8 envs
SMALL_GRID = {"rows": 8, "cols": 12, "min_start_goal_cells": 5, "num_obstacles": 2, "max_steps": 60}


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


def _gain(result) -> tuple[float, float]:
    return result.eval_returns[0][1], result.eval_returns[-1][1]


# ----------------------------------------------------------------------------------------------
# GridPath: DDQN with A* demonstrations
# ----------------------------------------------------------------------------------------------
def _small_grid_cfg(**sections):
    raw = {
        "experiment": {"name": "small_grid_ddqn", "algorithm": "dqn", "seed": 0},
        "env": {"id": "mrt_envs/GridPath-v0", "num_envs": 16, "kwargs": SMALL_GRID},
        "collector": {"frames_per_batch": 64, "total_frames": 10048, "learning_starts": 500},
        "buffer": {"capacity": 20000, "batch_size": 32},
        "optim": {"lr": 0.001, "updates_per_batch": 3, "max_grad_norm": 10.0},
        "loss": {"gamma": 0.95, "loss_function": "smooth_l1", "double_dqn": True, "delay_value": True,
                 "target_update_period": 200},
        "exploration": {"eps_start": 1.0, "eps_min": 0.05, "eps_decay": 1 - 3.0 / 10048},
        "network": {"encoder": "compact", "head_cells": [128], "preprocess": "onehot"},
        "demo": {"ratio": 0.5, "margin_loss": True},
        "logger": {"eval_episodes": 8, "eval_num_envs": 8},
    }
    for key, value in sections.items():
        raw[key].update(value)
    return from_dict(raw)


class UniformPolicy(TensorDictModuleBase):
    """Uniform random GridPath moves from its own generator: the baseline."""

    def __init__(self, seed: int = 0) -> None:
        super().__init__()
        self.in_keys, self.out_keys = ["observation"], ["action"]
        self.gen = torch.Generator().manual_seed(seed)

    def forward(self, td):
        td.set("action", torch.randint(0, 8, td.batch_size, generator=self.gen))
        return td


def success_rate(policy, cfg, seed: int, episodes: int = 64) -> float:
    """Fraction of the first ``episodes / B`` episodes of each of B worlds that reach the goal
    (GridPath terminates only on the goal), played deterministically."""
    env = make_env(cfg.env, seed)
    n = env.batch_size.numel()
    per_env = episodes // n
    outcomes: list[list[float]] = [[] for _ in range(n)]
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.reset()
        while not all(len(o) >= per_env for o in outcomes):
            td, nxt = env.step_and_maybe_reset(policy(td))
            done, reached = td["next", "done"].reshape(n), td["next", "terminated"].reshape(n)
            for i in done.nonzero().flatten().tolist():
                outcomes[i].append(float(reached[i]))
            td = nxt
    return sum(sum(o[:per_env]) for o in outcomes) / (per_env * n)


# the gridpath_fast preset's collection and replay ratio: 128 envs, 12 updates of 32 per 1,024 frames
PRESET_RATIO = {"env": {"num_envs": 128}, "collector": {"frames_per_batch": 1024, "total_frames": 40960,
                                                        "learning_starts": 2000},
                "optim": {"updates_per_batch": 12}, "exploration": {"eps_decay": 1 - 3.0 / 40960}}
# a 15 x 23 crop already sees the whole 8 x 12 map from any cell, at ~1/9 of the 43 x 75 crop's conv cost
SMALL_CROP = {**SMALL_GRID, "crop": [15, 23]}
THESIS_DQN = {"double_dqn": False, "delay_value": False, "target_update_period": 0}  # algorithm 1: no target net


@pytest.mark.parametrize("algorithm", ["ddqn", "dqn"])
def test_dqn_and_ddqn_with_astar_demos_beat_random_on_a_small_gridpath(algorithm):
    """8 x 12 map, 2 obstacles, start-goal >= 5 cells, 60 steps, 15 x 23 crop; DDQN, or the
    thesis's DQN without a target network (algorithm 1); compact encoder; half the episodes driven
    by A* with the DQfD margin loss; at the gridpath_fast preset's collection and replay ratio
    (128 envs, one update of 32 per ~85 frames), 82k frames / 948 updates, ~20 s on one thread.
    Measured, seeds 0 / 1 / 2, success over 128 held-out episodes (one per env): DDQN
    0.73 / 0.70 / 0.70, DQN 0.70 / 0.49 / 0.55, uniform random moves 0.16; eval return DDQN
    -177 -> -30 / -174 -> -44 / -173 -> -66, DQN -177 -> -25 / -174 -> -76 / -173 -> -70.
    (With half the frames DQN reached 0.30 / 0.10: it needs the longer run. The earlier 43 x 75
    crop took ~50 s for 41k frames, DDQN 0.48 / 0.56.)"""
    frames = 81920
    sections = {**PRESET_RATIO, "env": {**PRESET_RATIO["env"], "kwargs": SMALL_CROP},
                "collector": {**PRESET_RATIO["collector"], "total_frames": frames},
                "exploration": {"eps_decay": 1 - 3.0 / frames}}
    if algorithm == "dqn":
        sections["loss"] = THESIS_DQN
    cfg = _small_grid_cfg(**sections)
    result, parts = train_dqn(cfg)
    if algorithm == "dqn":
        assert parts.target_updater is None and not parts.loss.delay_value
    learned, random = success_rate(parts.policy, cfg, 777, 128), success_rate(UniformPolicy(0), cfg, 777, 128)
    assert random < 0.25, random
    assert learned >= max(random + 0.25, 2.5 * random), (learned, random, result.eval_returns)
    before, after = _gain(result)
    assert after >= before + 75, result.eval_returns


def test_the_margin_on_every_state_learns_the_small_gridpath_further():
    """gridpath_fast_margin's ingredients (the margin against A*'s moves in every sampled state,
    ties counted; dueling head; the newest frame only; 25 % A* episodes) on the small map above, at
    the same collection, replay ratio and 82k frames as the DQfD test (~20 s on one thread).
    Measured, seeds 0 / 1 / 2, success over the same 128 held-out episodes: 0.84 / 0.85 / 0.92
    (the DQfD margin on A*'s transitions only, above: 0.73 / 0.70 / 0.70; at 41k frames 0.75 /
    0.72 / 0.64); uniform random moves 0.16."""
    frames = 81920
    cfg = _small_grid_cfg(**{**PRESET_RATIO, "env": {**PRESET_RATIO["env"], "kwargs": SMALL_CROP},
                             "collector": {**PRESET_RATIO["collector"], "total_frames": frames},
                             "exploration": {"eps_decay": 1 - 3.0 / frames},
                             "demo": {"ratio": 0.25, "margin_loss": True, "margin_states": "all", "margin": 0.8},
                             "network": {"dueling": True, "frames": 1}})
    result, parts = train_dqn(cfg)
    learned, random = success_rate(parts.policy, cfg, 777, 128), success_rate(UniformPolicy(0), cfg, 777, 128)
    assert random < 0.25, random
    assert learned >= 0.75, (learned, result.eval_returns)


def test_ppo_shared_trunk_beats_random_on_a_small_gridpath():
    """The gridpath_ppo_fast preset (fig. 3.13: one trunk, softmax actor and value heads; 16 envs,
    memory 512, 4 epochs of 64, critic weight 0.01) on the map above with gamma 0.95, 41k frames
    (2,560 updates, ~50 s on one thread). Measured, seeds 0 / 1: success 0.69 / 0.67 over 128
    held-out episodes vs 0.11 for random moves (this env seed's draw), eval return -178 -> -34 /
    -174 -> -65, training return of the first / last 50 episodes -92 / -26 and -101 / -13. With
    critic weight 0.5 the shared trunk learnt the value only: 0.04 at 20k frames (see the preset)."""
    cfg = load_config("gridpath_ppo_fast", [*QUIET, *EVAL8, *[f"env.kwargs.{k}={v}" for k, v in SMALL_GRID.items()],
                                            "env.kwargs.crop=[15,23]", "loss.gamma=0.95",
                                            "collector.total_frames=40960", "eval.final_episodes=0"])
    result, parts = train_ppo(cfg)
    assert parts.policy.module[0] is parts.critic.module[0]  # the shared trunk
    learned, random = success_rate(parts.policy, cfg, 777, 128), success_rate(UniformPolicy(0), cfg, 777, 128)
    assert random < 0.25, random
    assert learned >= max(random + 0.25, 2.5 * random), (learned, random, result.eval_returns)
    before, after = _gain(result)
    assert after >= before + 75, result.eval_returns
    assert result.mean_return(last=50) >= result.mean_return(first=50) + 30


@pytest.mark.parametrize("ratio,num_envs", [(0.25, 16), (0.5, 16), (0.25, 6), (1 / 3, 5)])
def test_demonstrations_flow_into_the_replay_buffer_at_the_configured_ratio(ratio, num_envs):
    """The exploration policy of make_dqn (with ExpertMixer) through a Collector into the replay
    buffer, no updates: the k-th episode started (in step order, then env order) is a demo iff
    floor(k p) > floor((k - 1) p), so of the K episodes started exactly floor(K p) are demos; the
    mixer's own count is K (it reads the env's episode ids, so the Collector's probe call on its
    first reset counts nothing twice: with 6 or 5 envs and p = 1/4 or 1/3 a count of calls
    shifted the pattern); the finished ones match p up to the episodes still running, and every
    demo transition is A*'s move (the buffer stores the expert's action, not the agent's)."""
    cfg = _small_grid_cfg(demo={"ratio": ratio}, collector={"total_frames": 3200}, env={"num_envs": num_envs})
    setup(cfg)
    env = make_env(cfg.env, cfg.experiment.seed)
    parts = make_dqn(cfg, env)
    mixer = parts.exploration_policy.module[-1]
    buffer = make_replay_buffer(cfg.buffer.capacity, cfg.buffer.batch_size)
    frames_per_batch = 64 - 64 % num_envs
    collector = Collector(env, parts.exploration_policy, frames_per_batch=frames_per_batch,
                          total_frames=50 * frames_per_batch, auto_register_policy_transforms=False)
    flags: list[bool] = []  # demo flag of each episode start, in the order the mixer saw them
    for data in collector:  # [envs, time]
        start, demo = data["is_init"].squeeze(-1).T, data["demo"].squeeze(-1).T  # [time, envs]
        flags += demo[start].tolist()  # row-major: time first, then env index
        data = data.reshape(-1)
        data.names = None
        buffer.extend(data)
    collector.shutdown()
    assert len(flags) >= 60, len(flags)  # measured: 85 (p = 0.25, 16 envs), 111 (p = 0.5)
    assert flags == [mixer._is_demo_episode(k) for k in range(1, len(flags) + 1)]
    assert mixer.episodes_started == len(flags)
    stored = buffer[: len(buffer)]
    demo, done = stored["demo"].reshape(-1), stored["next", "done"].reshape(-1)
    start = stored["is_init"].reshape(-1)
    started, demo_started = int(start.sum()), int((start & demo).sum())
    assert started == len(flags) and demo_started == math.floor(started * ratio + 1e-9), (demo_started, started)
    episodes, demo_episodes = int(done.sum()), int((done & demo).sum())  # finished ones: within the running ones
    assert abs(demo_episodes - ratio * episodes) <= num_envs, (demo_episodes, episodes)
    assert torch.equal(stored["action"][demo], stored["expert_action"][demo].to(stored["action"].dtype))
    assert 0 < int(demo.sum()) < len(buffer)


# ----------------------------------------------------------------------------------------------
# motion control: PPO-Beta on PathFollow, DDPG and SAC on PointFollow
# ----------------------------------------------------------------------------------------------
def test_ppo_beta_improves_on_pathfollow():
    """pathfollow_fast (8 envs, GAE 0.95, Beta policy), 40,960 frames. Measured: eval return
    -65 -> 309, first / last 10 training episodes -108 / 301, loop 21 s. Through
    mrt_train.train.train, the dispatcher mrt-train runs."""
    result = train(load_config("pathfollow_fast", [*QUIET, *EVAL8, "collector.total_frames=40960"]))
    before, after = _gain(result)
    assert after >= before + 150, result.eval_returns
    assert result.mean_return(last=10) >= result.mean_return(first=10) + 100


def test_ppo_beta_on_64_envs_follows_the_path_on_held_out_episodes():
    """pathfollow_best_fast (pathfollow_best on 64 envs: the peers' PathFollow PPO preset) on a
    frame budget: the task solved on 32 episodes of a seed that is no training or model-selection
    seed, in the task's reward (no training-only shaping). Measured (seed 0, 163,840 frames, 40
    CPU-s of training on an idle machine): success 1.0, mean cross-track error 2.06 mm; the
    untrained policy on the same episodes: success 0.0, 59.8 mm."""
    from omegaconf import OmegaConf

    from mrt_train.common import evaluate_episodes, summarize_episodes

    cfg = load_config("pathfollow_best_fast", [*QUIET, "collector.max_seconds=0", "collector.total_frames=163840",
                                               "eval.final_episodes=0"])
    result, parts = train_ppo(cfg)
    assert result.frames >= 163840
    env_cfg = OmegaConf.merge(cfg.env, {"reward_shift": 0.0})
    env_cfg.kwargs.pop("cross_track_weight")
    env = make_env(env_cfg, 31_337, num_envs=32, evaluation=True)
    figures = summarize_episodes(evaluate_episodes(parts.policy, env, 32))
    assert figures["success_rate"] >= 0.9 and figures["tracking_error_mean_mm"] <= 3.0, figures


def test_ddpg_improves_on_pointfollow():
    """pointfollow_fast (DDPG, 4 envs, Gaussian noise annealed over the run), 20k frames with 8
    updates of 256 per 64 frames (2.5k updates, ~35 CPU-s), evaluated every 5k frames. DDPG here
    is chaotic in the seed path and can collapse late: after an env change the documented run
    (-113 -> 184 at 20k) ended at -46 without the periodic evaluations, and with them, in this
    test, at [-113, -110, -114, 147, -14] (a 16-episode final evaluation: -47), while a script
    run of the same seed gave [-113, -110, -113, 162, 162] and seeds 1 / 2 / 3
    [-118, -140, -50, 196, 184] / [-119, -134, 100, 117, 123] / [-122, -238, -128, 24, 148]. So the
    test asserts what the run keeps, its best evaluation (an untrained or random follower stays
    near -110 to -140), with a margin of 50-100 over the measured gains of 236-314."""
    result, _ = train_ddpg(load_config("pointfollow_fast", [*QUIET, *EVAL8, "collector.total_frames=20032",
                                                            "exploration.annealing_frames=20000",
                                                            "optim.updates_per_batch=8", "logger.eval_interval_frames=5000"]))
    before = result.eval_returns[0][1]
    best = max(r for _, r in result.eval_returns[1:])
    assert best >= before + 180, result.eval_returns


def test_thesis_point_follower_on_every_robot_keeps_the_formation():
    """Thesis sec. 3.5: a PointFollow policy copied to every robot of the triangle
    (mrt_train.marl.PerRobotPolicy; PointFollow's observation is the formation's "basic" one).
    Measured: PointFollow eval return -118 -> 210; on the formation (eval seed 123, 16 episodes)
    return 576, mean episode length 434 steps, success 0.25, mean |line error| 19 mm; standing
    still: return -148, 19 steps; uniform random: return -128, 15 steps (both abort within 2 s).
    (A DDPG follower trained for 20k frames reached success 1.0 at 12 mm, but costs 3x the time.)"""
    cfg = load_config("pathfollow_fast", [*QUIET, *EVAL8, "env.id=mrt_envs/PointFollow-v0",
                                          "collector.total_frames=40960"])  # PPO-Beta, fig. 3.16
    result, parts = train_ppo(cfg)
    before, after = _gain(result)
    assert after >= before + 150, result.eval_returns
    ev = {name: evaluate_formation(policy, formation_env_for(cfg.env, seed=123, num_envs=8), 16)
          for name, policy in [("ppo", PerRobotPolicy(parts.policy)), ("zero", ConstantPolicy()),
                               ("random", RandomPolicy(0))]}
    summary = {k: v.as_dict() for k, v in ev.items()}
    for baseline in ("zero", "random"):
        assert ev["ppo"].mean_return >= ev[baseline].mean_return + 400, summary
        assert ev["ppo"].mean_length >= 8 * ev[baseline].mean_length, summary
    assert ev["ppo"].line_error_mm < 40.0, summary  # far below the 170 mm abort distance, over ~430 steps


def test_sac_improves_on_pointfollow():
    """pointfollow_fast's env and buffer with SAC v2 (auto temperature, 64x64 nets, 8 updates of
    128 per 64 frames), 10k frames. Measured: eval return -120 -> 136 (16 episodes), loop 30 s."""
    result, _ = train_sac(load_config("pointfollow_fast", [*QUIET, *EVAL8, "experiment.algorithm=sac",
                                                           "collector.total_frames=10048",
                                                           "network.actor_cells=[64,64]", "network.critic_cells=[64,64]",
                                                           "optim.updates_per_batch=8", "buffer.batch_size=128"]))
    before, after = _gain(result)
    assert after >= before + 150, result.eval_returns


# the three off-policy learners on PathFollow, through mrt_train.train.train (what mrt-train runs);
# pointfollow_fast's env settings and buffer, evaluated on 16 held-out episodes (8 envs x 2)
EVAL16 = ["logger.eval_episodes=16", "logger.eval_num_envs=8", "eval.final_episodes=0"]
SAC_SMALL = ["experiment.algorithm=sac", "collector.total_frames=10048", "network.actor_cells=[64,64]",
             "network.critic_cells=[64,64]", "optim.updates_per_batch=8", "buffer.batch_size=128",
             "logger.eval_interval_frames=2500"]
OFF_POLICY_PATHFOLLOW = {
    # 20k frames, 2.4k updates, ~30 s. Measured, seeds 0 / 1 / 2: eval return -112 -> 55 (best 90),
    # -22 -> 146 (best 283), -27 -> 270 (DDPG's first evaluations swing; see the PointFollow test)
    "ddpg": (["collector.total_frames=20032", "exploration.annealing_frames=20000", "optim.updates_per_batch=8",
              "logger.eval_interval_frames=5000"], 120),
    # 10k frames, 1.1k updates, ~20 s. Measured, seeds 0 / 1 / 2 / 3: -103 -> 217, -112 -> 213,
    # -31 -> 216, -112 -> 303
    "sac_v2": (SAC_SMALL, 150),
    # the thesis's SAC with V and target V, same budget. Measured, seeds 0 / 1 / 2 / 3: -103 -> 203,
    # -112 -> 108, -31 -> 68, -112 -> 241 (seed 2 gains only 99: v1 is the less steady of the two here)
    "sac_v1": ([*SAC_SMALL, "loss.version=1"], 150),
}


@pytest.mark.parametrize("name", sorted(OFF_POLICY_PATHFOLLOW))
def test_ddpg_and_sac_improve_on_pathfollow(name):
    overrides, gain = OFF_POLICY_PATHFOLLOW[name]
    cfg = load_config("pointfollow_fast", [*QUIET, *EVAL16, "env.id=mrt_envs/PathFollow-v0", *overrides])
    result = train(cfg)
    before, after = _gain(result)
    assert after >= before + gain, result.eval_returns
