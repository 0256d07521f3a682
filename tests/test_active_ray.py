"""Training ACTOR with episode collection on Ray actors of a loopback cluster equals the in-process collection."""

from __future__ import annotations

import functools

import torch

from polypose.active.data import SceneSource, training_source
from polypose.active.distributed import LocalCollector, RayCollector
from polypose.active.policy import PolicyNet
from polypose.active.train import TrainOptions, train


def test_training_on_ray_actors_equals_the_local_run(ray_cluster, data_dir, tmp_path):
    torch.set_num_threads(1)
    factory = functools.partial(training_source, str(data_dir), "panoptic")
    scenes = SceneSource.load(data_dir)
    val = [scenes.evaluation("val", "multi", 0)[0]]
    opts = TrainOptions(updates=3, batch_sequences=3, validate_every=3, checkpoint_every=3, seed=7)
    net_a, st_a = train(scenes.training, val, tmp_path / "local", opts, collector=LocalCollector(factory))
    ray_collector = RayCollector(factory, 2, ray_cluster)  # 3 episodes per update over 2 actors on 2 nodes
    try:
        net_b, st_b = train(scenes.training, val, tmp_path / "ray", opts, collector=ray_collector)
    finally:
        ray_collector.close()
    for (k, a), (_, b) in zip(net_a.state_dict().items(), net_b.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    strip = [{k: v for k, v in row.items() if k != "elapsed_s"} for row in st_a.curve]
    assert strip == [{k: v for k, v in row.items() if k != "elapsed_s"} for row in st_b.curve]
    torch.manual_seed(opts.seed)  # what train() starts from: the updates did change it
    start = PolicyNet()
    assert any(not torch.equal(a, b) for a, b in zip(net_a.state_dict().values(), start.state_dict().values(),
                                                       strict=True))


def test_active_train_cli_with_workers(data_dir, tmp_path):
    """`polypose active train --workers 2 --no-ray` trains the policy the library trains with a local collector of
    per-episode random streams (the same weights, bit for bit), and writes its checkpoint and curve."""
    from typer.testing import CliRunner

    from polypose.active.train import load_policy
    from polypose.cli import app

    r = CliRunner().invoke(app, ["active", "train", "--out", str(tmp_path / "cli"), "--updates", "2", "--workers", "2",
                                 "--no-ray", "--data", str(data_dir)])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "cli" / "checkpoint.pt").is_file() and (tmp_path / "cli" / "curve.png").is_file()
    torch.set_num_threads(1)  # as the command does
    scenes = SceneSource.load(data_dir)
    val = [scenes.evaluation("val", kind, i)[0] for kind in ("multi", "single") for i in range(4)]  # the command's
    factory = functools.partial(training_source, str(data_dir), "panoptic")
    net, state = train(scenes.training, val, tmp_path / "lib", TrainOptions(updates=2), collector=LocalCollector(factory))
    cli = load_policy(tmp_path / "cli" / "policy.pt")  # validated once, at the last update: the final weights
    for (k, a), (_, b) in zip(net.state_dict().items(), cli.state_dict().items(), strict=True):
        assert torch.equal(a, b), k
    assert state.update == 2
