"""Deploying what mrt_train writes: tiny real checkpoints (a few hundred frames) of each role, the
deploy wrappers against the trainer's own policy on the same observation, the learned planner's
rollout and fallback, the refusals, and ``mrt-deploy sim`` with a checkpoint per role."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl.envs.utils import ExplorationType, set_exploration_type

from mrt_deploy import cli
from mrt_deploy.policies import (
    LearnedGridPlanner,
    PlanningError,
    PolicyLoadError,
    Policies,
    TrainedFollower,
    make_policy,
)
from mrt_deploy.runlog import read_log
from mrt_envs.maps import astar, path_cost
from mrt_envs.mission.config import MissionConfig
from mrt_train.checkpointing import BEST_NAME, load_components, read_metadata, run_signature
from mrt_train.common import make_env
from mrt_train.config import from_dict
from mrt_train.evaluate import build_policy

from _tiny_runs import QUICK, tiny_run, train_tiny

RUNS = {  # name: (preset, overrides) -- a few hundred frames each, ~3 s together
    "planner": tiny_run("planner"),
    "planner_crop": tiny_run("planner", "env.kwargs.crop=[31,51]"),  # not 43 x 75
    "path_follower": tiny_run("path_follower"),
    # the point follower on the extended observation, so both obs mappings are exercised
    "point_follower": tiny_run("point_follower", "env.kwargs.obs_mode=extended",
                               "env.obs_scale=[0.01,1.0,0.01,0.01,1.0,0.01,1.0]"),
    # ... and with the last command in its observation (the follower appends its own)
    "point_follower_cmd": tiny_run("point_follower", "env.kwargs.obs_mode=extended", "env.kwargs.last_command=true",
                                   "env.obs_scale=[0.01,1.0,0.01,0.01,1.0,0.01,1.0,0.01,1.0]"),
    # ... and with a 2-step preview of its reference before the last command
    "point_follower_preview": tiny_run("point_follower", "env.kwargs.obs_mode=extended", "env.kwargs.last_command=true",
                                       "env.kwargs.preview_steps=2",
                                       "env.obs_scale=[0.01,1.0,0.01,0.01,1.0,0.01,1.0,0.01,0.01,0.01,0.01,0.01,1.0]"),
    # ... and as a residual on Kanayama whose correction is low-pass filtered (the env appends its state)
    "point_follower_filtered": tiny_run("point_follower", "env.kwargs.obs_mode=extended",
                                        "env.obs_scale=[0.01,1.0,0.01,0.01,1.0,0.01,1.0]", "env.residual=kanayama",
                                        "env.residual_smoothing=0.5"),
}


@pytest.fixture(scope="module")
def ckpts(tmp_path_factory):
    return train_tiny(RUNS, tmp_path_factory.mktemp("ckpt"))


def _trainer(path, num_envs=4, seed=123):
    """The trainer's side: the run's env (its transforms) and its policy, loaded as mrt-eval does."""
    cfg = from_dict(read_metadata(path)["config"])
    env = make_env(cfg.env, seed, num_envs=num_envs)
    policy = build_policy(cfg, env)
    load_components(path, {"policy": policy}, run_signature(cfg, env))
    return env, policy


def _trainer_actions(env, policy):
    """Reset, and the env-unit actions the trainer's policy takes there (the env's own inverse transforms)."""
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = policy(td.clone())
    return env.transform.inv(td).get("action")


def _extended(core):
    """The mission's "extended" observation of the core's current state."""
    mode = core.obs_mode
    core.obs_mode = "extended"
    try:
        return core.observation()
    finally:
        core.obs_mode = mode


def test_path_follower_wrapper_equals_the_trainer_policy(ckpts):
    env, policy = _trainer(ckpts["path_follower"])
    ref = _trainer_actions(env, policy)
    core = env.base_env.core
    assert core.obs_mode == "basic"  # trained on 2 values, deployed on the mission's 7
    deployed = make_policy("path_follower", f"checkpoint:{ckpts['path_follower']}")
    assert isinstance(deployed, TrainedFollower)
    out = deployed(_extended(core))
    assert out.shape == (4, 2)
    torch.testing.assert_close(out, ref, rtol=0, atol=1e-5)
    assert not torch.allclose(ref[0], ref[1])  # a real policy, not a constant


def test_point_follower_wrapper_equals_the_trainer_policy_per_robot(ckpts):
    env, policy = _trainer(ckpts["point_follower"])
    ref = _trainer_actions(env, policy)
    core = env.base_env.core
    assert core.obs_mode == "extended"
    deployed = make_policy("point_follower", f"checkpoint:{ckpts['point_follower']}")
    obs = _extended(core)[:, 0]  # [4 worlds, 7]: used here as one formation of 4 robots
    out = deployed(obs.unsqueeze(0))
    assert out.shape == (1, 4, 2)
    torch.testing.assert_close(out[0], ref, rtol=0, atol=1e-5)


def test_point_follower_with_last_command_appends_its_own_previous_output(ckpts):
    from torchrl.envs.utils import step_mdp

    env, policy = _trainer(ckpts["point_follower_cmd"])
    core = env.base_env.core
    assert core.last_command and core.obs_dim == 9
    deployed = make_policy("point_follower", f"checkpoint:{ckpts['point_follower_cmd']}")
    assert isinstance(deployed, TrainedFollower) and deployed.last_command
    td = env.reset()
    for step in range(4):
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            td = policy(td)
        ref = env.transform.inv(td.clone()).get("action")
        mission_obs = core.observation()[:, 0, :7]  # the mission's 7 values: no command in them
        out = deployed(mission_obs.unsqueeze(0))  # the 4 worlds as one formation of 4 robots
        torch.testing.assert_close(out[0], ref, rtol=0, atol=1e-4)
        td = step_mdp(env.step(td))
    assert bool(core.command.abs().sum() > 0)  # the env saw non-zero commands: a real check
    td = env.reset()  # every world afresh: no command in flight
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        ref = env.transform.inv(policy(td).clone()).get("action")
    mission_obs = core.observation()[:, 0, :7].unsqueeze(0)
    stale = deployed(mission_obs)  # still appends the last output of the episode before
    deployed.reset()  # what the sequencer calls when the formation phase starts
    fresh = deployed(mission_obs)
    torch.testing.assert_close(fresh[0], ref, rtol=0, atol=1e-4)
    assert not torch.allclose(stale, fresh, atol=1e-4)


def test_a_filtered_residual_keeps_its_own_filter_state_as_the_env_does(ckpts):
    """env.residual_smoothing: the env appends the filtered correction to the observation; the
    deployed follower, fed the mission's 7 values, keeps that state itself and acts as the env does."""
    from torchrl.envs.utils import step_mdp

    env, policy = _trainer(ckpts["point_follower_filtered"])
    core = env.base_env.core
    assert env.observation_spec["observation"].shape[-1] == 9  # 7 + the filter's state
    deployed = make_policy("point_follower", f"checkpoint:{ckpts['point_follower_filtered']}")
    assert isinstance(deployed, TrainedFollower) and deployed.trained.filter is not None
    td = env.reset()
    for step in range(5):
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            td = policy(td)
        ref = env.transform.inv(td.clone()).get("action")
        out = deployed(core.observation()[:, 0, :7].unsqueeze(0))  # the 4 worlds as one formation of 4 robots
        torch.testing.assert_close(out[0], ref, rtol=0, atol=1e-4)
        td = step_mdp(env.step(td))
        # the env's state after the step is the deployed follower's own
        torch.testing.assert_close(td["observation"][:, 7:], deployed.trained._correction, rtol=0, atol=1e-6)
    assert bool(td["observation"][:, 7:].abs().sum() > 0)  # the filter held a non-zero correction: a real check
    deployed.reset()
    assert deployed.trained._correction is None


def test_point_follower_with_a_preview_reads_it_from_the_mission_core(ckpts):
    from torchrl.envs.utils import step_mdp

    from mrt_envs.mission import run_mission

    env, policy = _trainer(ckpts["point_follower_preview"])
    core = env.base_env.core
    assert core.preview_steps == 2 and core.obs_dim == 7 + 4 + 2
    deployed = make_policy("point_follower", f"checkpoint:{ckpts['point_follower_preview']}")
    assert isinstance(deployed, TrainedFollower) and deployed.preview_steps == 2
    td = env.reset()
    for _ in range(4):
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            td = policy(td)
        ref = env.transform.inv(td.clone()).get("action")
        mission_obs = core.observation()[:, 0, :11]  # extended + the preview: what the mission's core builds
        torch.testing.assert_close(deployed(mission_obs.unsqueeze(0))[0], ref, rtol=0, atol=1e-4)
        td = step_mdp(env.step(td))
    with pytest.raises(ValueError, match=r"preview_steps=2 \[\.\.\., 11\]"):
        deployed(core.observation()[:, 0, :7].unsqueeze(0))  # a core without the preview
    seen = []

    def spy(seq):
        if seq.track_core is not None:
            seen.append(seq.track_core.preview_steps)

    # the sequencer builds its formation core with the follower's preview (a short mission: any end will do)
    run_mission(3, point_follower=deployed, on_step=spy, config=MissionConfig(formation_max_s=2.0))
    assert seen and set(seen) == {2}


@pytest.mark.parametrize("name,crop", [("planner", (43, 75)), ("planner_crop", (31, 51))])
def test_planner_policy_equals_the_trainer_policy(ckpts, name, crop):
    env, policy = _trainer(ckpts[name])
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        ref = policy(td.clone()).get("action")
    planner = make_policy("planner", f"checkpoint:{ckpts[name]}")
    assert isinstance(planner, LearnedGridPlanner)
    assert torch.equal(planner.trained(td.get("observation")), ref)
    assert planner._core((24, 40)).obs_shape == (4, *crop)  # the mission grid seen through the trained crop


def _expert_planner(planner, shape):
    """The planner's rollout with its policy replaced by the env's A* expert move."""
    core = planner._core(shape)
    planner.trained, planner.decoding = (lambda obs: core.expert_action()), "greedy"  # a stand-in has no Q-values
    return planner


def test_learned_planner_rollout_reaches_the_goal_on_the_mission_grid(ckpts):
    free = np.ones((24, 40), bool)
    free[4:18, 12:15] = False
    start, goal = (10, 3), (12, 30)
    planner = _expert_planner(make_policy("planner", f"checkpoint:{ckpts['planner']}"), free.shape)
    path = planner.plan(free, start, goal)
    assert path[0] == start and path[-1] == goal
    assert all(free[c] for c in path)
    assert all(max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1 for a, b in zip(path, path[1:]))
    assert path_cost(path) == pytest.approx(path_cost(astar(free, start, goal)))
    assert planner.last_rollout["reached"] and not planner.events
    assert planner.plan(free, start, start) == [start]
    assert planner.plan(free, start, (10, 13)) is None  # goal on an obstacle, as A* answers
    walled = free.copy()
    walled[:, 20] = False
    assert planner.plan(walled, start, goal) is None  # unreachable


def test_learned_planner_that_loops_raises_or_falls_back_to_astar(ckpts):
    free = np.ones((24, 40), bool)
    spec = f"checkpoint:{ckpts['planner']}"
    stuck = make_policy("planner", spec)
    stuck.trained, stuck.decoding = (lambda obs: torch.tensor([1])), "greedy"  # always "up": bumps into the wall
    with pytest.raises(PlanningError, match="--planner-fallback astar"):
        stuck.plan(free, (5, 5), (20, 30))
    assert "loops" in stuck.last_rollout["why"]
    rescued = Policies.from_specs(planner=spec, planner_fallback="astar").planner
    rescued.trained, rescued.decoding = stuck.trained, "greedy"
    path = rescued.plan(free, (5, 5), (20, 30))
    assert path == astar(free, (5, 5), (20, 30))
    assert len(rescued.events) == 1 and "A*" in rescued.events[0]


def test_role_mismatch_and_corrupted_checkpoints_are_refused(ckpts, tmp_path):
    with pytest.raises(PolicyLoadError, match="GridPath-v0.*path follower needs a mrt_envs/PathFollow-v0"):
        make_policy("path_follower", f"checkpoint:{ckpts['planner']}")
    with pytest.raises(PolicyLoadError, match="PathFollow-v0.*planner needs a mrt_envs/GridPath-v0"):
        make_policy("planner", f"checkpoint:{ckpts['path_follower']}")
    with pytest.raises(PolicyLoadError, match="point follower needs"):
        make_policy("point_follower", f"checkpoint:{ckpts['path_follower']}")
    bad = tmp_path / "bad.torchrl"
    bad.write_bytes(ckpts["path_follower"].read_bytes()[:3000])
    with pytest.raises(PolicyLoadError, match="corrupted") as err:
        make_policy("path_follower", f"checkpoint:{bad}")
    assert str(bad) in str(err.value)
    with pytest.raises(PolicyLoadError, match="planner-fallback"):
        make_policy("planner", f"checkpoint:{ckpts['planner']}", planner_fallback="dijkstra")


def test_cli_refuses_a_role_mismatch_before_anything_runs(ckpts, tmp_path, capsys):
    rc = cli.main(["sim", "--short", "--camera-width", "960", "--top-view-px-per-mm", "0.5", "--no-video",
                   "--path-follower", f"checkpoint:{ckpts['planner']}", "--out", str(tmp_path)])
    assert rc == 2
    assert "GridPath-v0" in capsys.readouterr().err
    assert not (tmp_path / "run.jsonl").exists()


def test_sim_stops_before_anything_moves_when_the_learned_planner_fails(ckpts, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(LearnedGridPlanner, "_rollout", lambda self, core, policy, start, limit: (None, "stub failure"))
    rc = cli.main(["sim", "--short", "--camera-width", "960", "--top-view-px-per-mm", "0.5", "--no-video",
                   "--planner", f"checkpoint:{ckpts['planner']}", "--out", str(tmp_path)])
    assert rc == 1
    err = capsys.readouterr().err
    assert "stub failure" in err and "--planner-fallback astar" in err
    log = read_log(tmp_path / "run.jsonl")
    assert log.end["reason_kind"] == "exception" and not log.steps  # no command was ever sent


def test_sim_runs_with_a_checkpoint_per_role(ckpts, tmp_path, capsys):
    """Barely trained followers need not finish: the loop must run them without crashing."""
    rc = cli.main(["sim", "--short", "--camera-width", "960", "--top-view-px-per-mm", "0.5", "--no-video",
                   "--max-steps", "25", "--planner", f"checkpoint:{ckpts['planner']}", "--planner-fallback",
                   "astar", "--path-follower", f"checkpoint:{ckpts['path_follower']}",
                   "--point-follower", f"checkpoint:{ckpts['point_follower']}", "--out", str(tmp_path)])
    assert rc in (0, 1), capsys.readouterr().err
    log = read_log(tmp_path / "run.jsonl")
    assert log.end is not None and log.end["reason_kind"] in (None, "max_steps", "too_close", "out_of_arena")
    assert log.header["policies"]["path_follower"].endswith(BEST_NAME)
    assert log.header["policies"]["planner_fallback"] == "astar"
    assert len(log.steps) > 1


def test_sim_mission_completes_with_the_learned_planner_and_astar_fallback(ckpts, tmp_path, capsys):
    rc = cli.main(["sim", "--short", "--camera-width", "960", "--top-view-px-per-mm", "0.5", "--no-video",
                   "--planner", f"checkpoint:{ckpts['planner']}", "--planner-fallback", "astar",
                   "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0, out
    log = read_log(tmp_path / "run.jsonl")
    assert log.end["success"]
    fallbacks = [e["message"] for e in log.events if e["message"].startswith("planner:")]
    assert all("planned with A* instead" in m for m in fallbacks)


def test_formation_checkpoint_as_point_follower_equals_the_trainer_policy(tmp_path):
    """An IPPO checkpoint of Formation-v0 serves the mission's formation phase as one world."""
    from mrt_train.marl import load_marl_config, make_formation_env, train_marl

    cfg = load_marl_config("formation_ippo_fast", QUICK + [
        "collector.total_frames=256", "collector.frames_per_batch=256", "buffer.batch_size=64", "loss.epochs=1",
        f"checkpoint.dir={tmp_path}"])
    train_marl(cfg)
    path = tmp_path / BEST_NAME
    cfg = from_dict(read_metadata(path)["config"])
    env = make_formation_env(cfg.env, 7, num_envs=1)
    policy = build_policy(cfg, env)
    load_components(path, {"policy": policy}, run_signature(cfg, env))
    td = env.reset()
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = policy(td.clone())
    ref = env.transform.inv(td).get(("agents", "action"))  # [1, 3, 2]
    deployed = make_policy("point_follower", f"checkpoint:{path}")
    assert deployed.num_robots == 3
    obs = env.base_env.core.observation()  # the same TrackCore observation the sequencer builds
    torch.testing.assert_close(deployed(obs), ref, rtol=0, atol=1e-5)
    policies = Policies(planner=None, path_follower=None, point_follower=deployed,
                        specs={"point_follower": f"checkpoint:{path}"})
    policies.check_robots(3)
    with pytest.raises(PolicyLoadError, match="formation policy of 3 robots"):
        policies.check_robots(4)
    with pytest.raises(PolicyLoadError, match="Formation-v0.*path follower needs"):
        make_policy("path_follower", f"checkpoint:{path}")
