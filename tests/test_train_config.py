"""Presets: the thesis tables 3.4-3.9 verbatim, and a loader that names the bad key."""

from __future__ import annotations

import pytest

from mrt_train.config import ConfigError, available_presets, eps_annealing_steps, from_dict, load_config

THESIS_RUNS = [
    "gridpath_dqn_conv", "gridpath_dqn_resnet18", "gridpath_dqn_resnet50", "gridpath_ddqn", "gridpath_ppo",
    "gridpath_ddqn_astar25", "gridpath_ddqn_astar50", "gridpath_ddqn_astar75",
] + [f"{task}_{alg}{dist}" for task in ("pathfollow", "pointfollow") for alg in ("ppo", "ddpg", "sac")
     for dist in ("", "_dist")]

# (key, value) per thesis table, copied from the thesis text
TABLE_3_4 = {"collector.total_episodes": 10000, "env.kwargs.max_steps": 1000, "optim.lr": 0.001, "loss.gamma": 0.99,
             "exploration.eps_start": 1.0, "exploration.eps_min": 0.01, "exploration.eps_decay": 0.99999,
             "buffer.capacity": 5000, "buffer.batch_size": 64}
TABLE_3_5 = {**TABLE_3_4, "buffer.batch_size": 16, "loss.target_update_period": 2000, "loss.double_dqn": True}
TABLE_3_6 = {"collector.total_episodes": 10000, "env.kwargs.max_steps": 1000, "optim.lr": 0.001, "loss.gamma": 0.99,
             "loss.clip_epsilon": 0.1, "loss.epochs": 30, "collector.frames_per_batch": 256, "buffer.batch_size": 32}
TABLE_3_7 = {"collector.total_episodes": 500, "env.kwargs.max_steps": 400, "optim.lr": 0.001, "loss.gamma": 0.99,
             "loss.clip_epsilon": 0.1, "loss.epochs": 20, "collector.frames_per_batch": 1024, "buffer.batch_size": 128}
TABLE_3_8 = {"collector.total_episodes": 500, "env.kwargs.max_steps": 400, "optim.actor_lr": 0.0005,
             "optim.critic_lr": 0.001, "loss.gamma": 0.99, "loss.tau": 0.001, "buffer.capacity": 10000,
             "buffer.batch_size": 128}
TABLE_3_9 = {**TABLE_3_8, "optim.actor_lr": 0.001, "loss.version": 1}


def _expected(name: str) -> dict:
    if name.startswith("gridpath_dqn"):
        return TABLE_3_4
    if name.startswith("gridpath_ddqn"):
        return TABLE_3_5
    if name == "gridpath_ppo":
        return TABLE_3_6
    return {"ppo": TABLE_3_7, "ddpg": TABLE_3_8, "sac": TABLE_3_9}[name.split("_")[1]]


def _get(cfg, dotted: str):
    node = cfg
    for part in dotted.split("."):
        node = node[part]
    return node


@pytest.mark.parametrize("name", THESIS_RUNS)
def test_thesis_presets_hold_the_tables_verbatim(name):
    assert name in available_presets()
    cfg = load_config(name)
    for key, value in _expected(name).items():
        assert _get(cfg, key) == value, f"{name}: {key}"
    assert cfg.experiment.name == name
    assert ("disturbance" in cfg.env.kwargs) == name.endswith("_dist")


def test_astar_presets_set_the_demo_ratio_and_resnet_encoders():
    assert [load_config(f"gridpath_ddqn_astar{r}").demo.ratio for r in (25, 50, 75)] == [0.25, 0.5, 0.75]
    assert load_config("gridpath_ddqn").demo.ratio == 0.0
    assert [load_config(f"gridpath_dqn_{n}").network.encoder for n in ("conv", "resnet18", "resnet50")] == [
        "conv", "resnet18", "resnet50"]
    assert load_config("gridpath_dqn_conv").loss.delay_value is False  # algorithm 1 has no target network


def test_every_algorithm_has_one_trainer_and_every_encoder_validates():
    """One dispatch table (mrt_train.train.TRAINERS) over config.ALGORITHMS, and network.encoder's
    validation is the list of encoders that exist (mrt_train.networks.ENCODERS)."""
    from mrt_train import networks
    from mrt_train.config import ALGORITHMS
    from mrt_train.train import TRAINERS, trainer

    assert tuple(TRAINERS) == ALGORITHMS
    for alg in ALGORITHMS:
        assert callable(trainer(alg)) and trainer(alg).__name__.startswith("train_")
    for name in networks.ENCODERS:
        assert load_config("gridpath_fast", [f"network.encoder={name}"]).network.encoder == name
    with pytest.raises(ConfigError, match="network.encoder"):
        load_config("gridpath_fast", ["network.encoder=vgg"])


def test_fast_presets_exist_per_task():
    for name in ("gridpath_fast", "gridpath_ppo_fast", "pathfollow_fast", "pointfollow_fast"):
        cfg = load_config(name)
        assert cfg.experiment.source.startswith("fast")


def test_epsilon_decay_of_table_3_4_becomes_the_same_number_of_linear_steps():
    assert eps_annealing_steps(1.0, 0.01, 0.99999) == 460_515  # 1.0 * 0.99999**460515 ~= 0.01


@pytest.mark.parametrize("override, key", [
    (["loss.gama=0.9"], "loss.gama"),
    (["loss.gamma=1.5"], "loss.gamma"),
    (["optim.lr=-1"], "optim.lr"),
    (["optim.lr=fast"], "optim.lr"),
    (["demo.ratio=1.5"], "demo.ratio"),
    (["buffer.batch_size=0"], "buffer.batch_size"),
    (["network.encoder=vgg"], "network.encoder"),
    (["loss.delay_value=false"], "loss.double_dqn"),
    (["experiment.algorithm=a3c"], "experiment.algorithm"),
    (["experiment.seed=-1"], "experiment.seed"),  # numpy's seeding refused these with a traceback
    ([f"experiment.seed={2**70}"], "experiment.seed"),
    (["env.id=this:Nope-v0"], "env.id"),  # a gymnasium id module:Name would import the module
])
def test_loader_fails_naming_the_bad_key(override, key):
    with pytest.raises(ConfigError) as err:
        load_config("gridpath_ddqn", override)
    assert str(err.value).startswith(key)


def test_ppo_minibatch_must_divide_the_memory():
    with pytest.raises(ConfigError, match="^buffer.batch_size"):
        load_config("pathfollow_ppo", ["buffer.batch_size=100"])


def test_overrides_and_unknown_preset():
    cfg = load_config("gridpath_ddqn", ["optim.lr=0.0003", "env.kwargs.min_start_goal_cells=8"])
    assert cfg.optim.lr == 0.0003 and cfg.env.kwargs.min_start_goal_cells == 8
    with pytest.raises(ConfigError, match="no config"):
        load_config("gridpath_nonexistent")


def test_from_dict_needs_a_stopping_rule():
    with pytest.raises(ConfigError, match="^collector.total_frames"):
        from_dict({"experiment": {"algorithm": "dqn"}, "collector": {"total_frames": -1, "total_episodes": -1}})


def test_family_env_configs_instantiate_their_env():
    """The custom TorchRL EnvConfig entries (env=mrt_gridpath, ...) build their env through
    hydra.utils.instantiate, as the app builds its training env."""
    import hydra
    from omegaconf import OmegaConf

    from mrt_train.app import FAMILY_ENV_CONFIGS

    assert sorted(FAMILY_ENV_CONFIGS) == ["mrt_formation", "mrt_gridpath", "mrt_pathfollow", "mrt_pointfollow"]
    node = OmegaConf.structured(FAMILY_ENV_CONFIGS["mrt_pointfollow"](num_envs=2, kwargs={"max_steps": 10}))
    assert node.env_id == "mrt_envs/PointFollow-v0"
    env = hydra.utils.instantiate(node)
    assert env.batch_size == (2,) and env.rollout(3).shape == (2, 3)
    grid = hydra.utils.instantiate(OmegaConf.structured(FAMILY_ENV_CONFIGS["mrt_gridpath"](num_envs=1)))
    assert grid.reset()["observation"].shape[-3:] == (4, 43, 75)
