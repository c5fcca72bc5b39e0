"""Q-ensembles (mrt_train.ensemble): the mean-Q argmax, the members' configs, the config checks,
and a whole ensemble run (two members trained in two processes, merged, loaded back safely)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import QValueActor

from mrt_train.checkpointing import CheckpointMismatch, load_components, read_metadata, run_signature
from mrt_train.common import make_env
from mrt_train.config import ConfigError, load_config
from mrt_train.archive import file_sha256
from mrt_train.ensemble import EnsembleQ, make_ensemble, member_config

pytest.importorskip("mrt_envs.torchrl_envs")

TOY = "standin/toygrid_ddqn_astar"
TINY_GRID = ["env.num_envs=4", "env.kwargs.max_steps=30", "env.kwargs.rows=8", "env.kwargs.cols=12",
             "env.kwargs.crop=[15,23]", "env.kwargs.min_start_goal_cells=3"]


class _Fixed(torch.nn.Module):
    """The same Q-values in every state."""

    def __init__(self, values: list[float]) -> None:
        super().__init__()
        self.register_buffer("values", torch.tensor(values))

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.values.expand(*observation.shape[:-1], -1)


def _actor(values: list[float]) -> QValueActor:
    from torchrl.data import Categorical

    return QValueActor(TensorDictModule(_Fixed(values), in_keys=["observation"], out_keys=["action_value"]),
                       in_keys=["observation"], spec=Categorical(len(values)))


def test_the_argmax_of_the_mean_not_of_a_vote():
    # member a prefers move 0 by 0.1, member b move 1 by 1.0: the mean picks 1; a third like a
    # does not outvote b (the mean of 0.1 + 0.1 against 1.0 still favours move 1)
    a, b = [1.0, 0.9, 0.0], [0.0, 1.0, 0.0]
    td = TensorDict({"observation": torch.zeros(5, 2)}, batch_size=[5])
    out = EnsembleQ([_actor(a), _actor(b)])(td)
    assert out["action"].tolist() == [1] * 5
    assert torch.allclose(out["action_value"], torch.tensor([0.5, 0.95, 0.0]).expand(5, -1))
    assert EnsembleQ([_actor(a), _actor(a), _actor(b)])(td.clone())["action"].tolist() == [1] * 5
    assert EnsembleQ([_actor(a), _actor([2.0, 0.0, 0.0])])(td.clone())["action"].tolist() == [0] * 5
    with pytest.raises(ValueError, match=">= 2 members"):
        EnsembleQ([_actor(a)])


def test_members_get_their_own_seeds_folders_and_one_net():
    cfg = load_config(TOY, ["network.ensemble=3", "experiment.seed=2", "checkpoint.dir=/x/ck", "logger.log_dir=/x/log"])
    members = [member_config(cfg, k) for k in range(3)]
    assert [int(m.experiment.seed) for m in members] == [6, 7, 8]  # K * seed + k: seeds 0 and 1 share none
    assert {int(member_config(load_config(TOY, ["network.ensemble=3", f"experiment.seed={s}"]), k).experiment.seed)
            for s in (0, 1) for k in range(3)} == set(range(6))
    assert [m.checkpoint.dir for m in members] == [f"/x/ck/member{k}" for k in range(3)]
    assert [m.logger.log_dir for m in members] == [f"/x/log/member{k}" for k in range(3)]
    assert all(m.network.ensemble == 1 and m.eval.final_episodes == 0 for m in members)
    assert cfg.network.ensemble == 3 and cfg.experiment.seed == 2  # the ensemble's own config is untouched
    with pytest.raises(ValueError, match="members 0 .. 2"):
        member_config(cfg, 3)


@pytest.mark.parametrize("overrides, match", [
    (["network.ensemble=0"], "network.ensemble.*>= 1"),
    (["network.ensemble=2", "collector.backend=ray"], "local processes"),
    (["network.ensemble=2", "checkpoint.resume=auto"], "does not resume"),
])
def test_bad_ensemble_settings_are_refused(overrides, match):
    with pytest.raises(ConfigError, match=match):
        load_config(TOY, overrides)


def test_an_ensemble_needs_a_q_policy():
    with pytest.raises(ConfigError, match="algorithm=dqn"):
        load_config("pointfollow_fast", ["network.ensemble=2"])


def test_mirrored_decoding_mirrors_every_member():
    from mrt_train.decoding import MirroredQ, decode

    cfg = load_config("gridpath_fast", [*TINY_GRID, "network.ensemble=2"])
    env = make_env(cfg.env, 3, num_envs=4)
    torch.manual_seed(0)
    ens = make_ensemble(cfg, env)
    td = env.reset()
    mirrored = decode(ens, env, "mirrored")
    assert isinstance(mirrored, EnsembleQ) and all(isinstance(m, MirroredQ) for m in mirrored.members)
    want = torch.stack([MirroredQ(m)(td.clone())["action_value"] for m in ens.members]).mean(0)
    got = mirrored(td.clone())
    assert torch.allclose(got["action_value"], want)
    assert torch.equal(got["action"].reshape(-1), want.argmax(-1).reshape(-1))
    plain = ens(td.clone())["action_value"]
    assert not torch.allclose(plain, want)  # an untrained net is not reflection-invariant: the views differ


@pytest.fixture(scope="module")
def ensemble_run(tmp_path_factory):
    from mrt_train.train import train

    folder = tmp_path_factory.mktemp("ens")
    cfg = load_config(TOY, [f"checkpoint.dir={folder / 'ck'}", "checkpoint.interval_frames=320", "logger.backend=''",
                            "logger.progress_bar=false", "logger.eval_episodes=4", "collector.total_frames=640",
                            "collector.learning_starts=128", "network.ensemble=2", "eval.final_episodes=6"])
    return cfg, train(cfg), folder / "ck"


def test_an_ensemble_run_trains_its_members_and_saves_their_mean(ensemble_run):
    cfg, result, folder = ensemble_run
    meta = read_metadata(folder / "best.torchrl")
    assert meta["signature"]["network"].endswith("/ensemble2")
    records = meta["ensemble"]
    assert [r["seed"] for r in records] == [0, 1]
    for k, r in enumerate(records):
        path = folder / f"member{k}" / "best.torchrl"
        assert Path(r["checkpoint"]) == path and r["sha256"] == file_sha256(path)
    assert result.frames == 2 * 640 == meta["frames"]
    assert result.final_eval["episodes"] == 6 and meta["eval"]["final"]["episodes"] == 6
    # the merged file holds exactly the members' chosen nets
    env = make_env(cfg.env, 0)
    ens = make_ensemble(cfg, env)
    load_components(folder / "best.torchrl", {"policy": ens}, run_signature(cfg, env))
    for k, member in enumerate(ens.members):
        alone = make_ensemble(cfg, env).members[0]
        load_components(folder / f"member{k}" / "best.torchrl", {"policy": alone}, run_signature(member_config(cfg, k), env))
        for (name, p), q in zip(member.state_dict().items(), alone.state_dict().values()):
            assert torch.equal(p, q), name


def test_an_ensemble_checkpoint_and_a_one_net_checkpoint_do_not_mix(ensemble_run):
    cfg, _, folder = ensemble_run
    env = make_env(cfg.env, 0)
    one = member_config(cfg, 0)
    from mrt_train.algorithms.dqn import make_q_actor

    with pytest.raises(CheckpointMismatch, match="network"):
        load_components(folder / "best.torchrl", {"policy": make_q_actor(one, env)}, run_signature(one, env))
    with pytest.raises(CheckpointMismatch, match="network"):
        load_components(folder / "member0" / "best.torchrl", {"policy": make_ensemble(cfg, env)},
                        run_signature(cfg, env))


def test_mrt_eval_plays_an_ensemble_checkpoint(ensemble_run):
    from mrt_train.evaluate import evaluate_checkpoint

    _, _, folder = ensemble_run
    figures = evaluate_checkpoint(folder / "best.torchrl", episodes=5, seed=123)
    assert figures["episodes"] == 5 and figures["checkpoint_frames"] == 1280
