"""The trainer: the fine-tuning loss is what the config says, versions advance, metrics are written."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from agent.episodes import Episode
from agent.errors import DataError
from agent.policy import OnlineTrial, PolicyTrainer, TrainerConfig
from agent.policy.dataset import episodes_to_batch, trials_to_batch
from agent.policy.distributions import categorical_log_prob
from agent.policy.losses import bc_loss, reinforce_loss
from agent.policy.trainer import METRICS_COLUMNS, MetricsLog
from agent.types import PrimitiveType
from tests.policy.bandit import noisy_demos, render, tiny_policy_config

pytestmark = pytest.mark.unit

# The paper's plain objective (no ratio clip): the tests below check its terms exactly; the clip (on by
# default) has tests of its own at the end.
FAST = TrainerConfig(bc_max_epochs=3, online_gradient_steps=3, online_clip_low=None)


@pytest.fixture(scope="module")
def demos() -> list[Episode]:
    return noisy_demos(np.random.default_rng(0), 4)


@pytest.fixture(scope="module")
def bc_checkpoint(tmp_path_factory: pytest.TempPathFactory, demos: list[Episode]) -> Path:
    run_dir = tmp_path_factory.mktemp("bc")
    return PolicyTrainer(tiny_policy_config(), FAST, run_dir).train_bc(demos).checkpoint


def _trials(trainer: PolicyTrainer, n: int, seed: int = 0) -> list[OnlineTrial]:
    rng = np.random.default_rng(seed)
    trials = []
    for i in range(n):
        image = render("knob", rng)
        s = trainer.policy.sample(image)
        trials.append(
            OnlineTrial(
                image_rgb=image,
                image_depth_m=None,
                types=s.types,
                grasp_offset=s.grasp_offset,
                params=s.params,
                reward=float(i % 2),
            )
        )
    return trials


def _trainer(tmp_path: Path, bc: Path, **changes: Any) -> PolicyTrainer:
    return PolicyTrainer(
        tiny_policy_config(), dataclasses.replace(FAST, **changes), tmp_path, init_checkpoint=bc
    )


def test_a_resumed_run_steps_at_the_configured_rate_not_the_saved_one(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    first = _trainer(tmp_path, bc_checkpoint)
    first.online_update(_trials(first, 3), demos)
    slower = dataclasses.replace(FAST, online_learning_rate=1e-5)
    resumed = PolicyTrainer(tiny_policy_config(), slower, tmp_path)
    assert resumed.version == 1
    assert [g["lr"] for g in resumed._optimizer().param_groups] == [1e-5]


def test_offline_batch_is_as_large_as_the_online_batch_by_default(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    trainer = _trainer(tmp_path, bc_checkpoint)
    result = trainer.online_update(_trials(trainer, 5), demos)
    assert [(s.online_batch_size, s.offline_batch_size) for s in result.steps] == [(5, 5)] * 3


def test_offline_batch_size_follows_the_config(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    trainer = _trainer(tmp_path, bc_checkpoint, offline_batch_size=2)
    result = trainer.online_update(_trials(trainer, 5), demos)
    assert {s.offline_batch_size for s in result.steps} == {2}


def test_loss_is_online_plus_alpha_times_offline(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    trainer = _trainer(tmp_path, bc_checkpoint, alpha=0.25)
    result = trainer.online_update(_trials(trainer, 5), demos)
    for step in result.steps:
        assert step.loss == pytest.approx(step.loss_online + 0.25 * step.loss_offline, rel=1e-5)
        assert step.loss_offline != 0.0


def test_alpha_zero_ignores_the_offline_demos(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    a = _trainer(tmp_path / "a", bc_checkpoint, alpha=0.0)
    b = _trainer(tmp_path / "b", bc_checkpoint, alpha=0.0)
    trials = _trials(a, 4)
    a.online_update(trials, demos)
    b.online_update(trials, demos[:1])
    image = render("lever", np.random.default_rng(5))
    assert a.policy.sample(image, seed=1) == b.policy.sample(image, seed=1)


def test_update_writes_a_new_version_and_keeps_the_bc_checkpoint(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    trainer = _trainer(tmp_path, bc_checkpoint)
    trainer.online_update(_trials(trainer, 5), demos)
    trainer.online_update(_trials(trainer, 5, seed=1), demos)
    assert trainer.store.versions() == [0, 1, 2]
    assert trainer.policy.sample(render("knob", np.random.default_rng(0))).policy_version == 2
    assert PolicyTrainer(tiny_policy_config(), FAST, tmp_path).version == 2


def test_an_update_rerun_after_a_crash_gives_the_same_version(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    first = _trainer(tmp_path / "a", bc_checkpoint)
    trials = _trials(first, 5)
    first.online_update(trials, demos)
    (tmp_path / "a" / "checkpoints" / "policy-v00001.pt").unlink()  # the crash: v1 never reached disk
    rerun = PolicyTrainer(tiny_policy_config(), FAST, tmp_path / "a")
    rerun.online_update(trials, demos)
    image = render("lever", np.random.default_rng(5))
    assert rerun.policy.sample(image, seed=3) == first.policy.sample(image, seed=3)


def test_update_before_bc_is_refused(tmp_path: Path, demos: list[Episode]) -> None:
    trainer = PolicyTrainer(tiny_policy_config(), FAST, tmp_path)
    with pytest.raises(DataError, match="needs a trained policy"):
        trainer.online_update(_trials(trainer, 2), demos)


def test_metrics_csv_has_a_row_per_bc_epoch_and_per_online_step(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    trainer = PolicyTrainer(tiny_policy_config(), FAST, tmp_path)
    result = trainer.train_bc(demos)
    trainer.online_update(_trials(trainer, 5), demos)
    with (tmp_path / "metrics.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["phase"] for r in rows] == ["bc"] * result.epochs_run + ["online"] * 3
    assert all(float(r["val_loss"]) == float(r["val_loss"]) for r in rows[: result.epochs_run])
    assert {r["version"] for r in rows[result.epochs_run :]} == {"1"}


def test_bc_stops_early_when_the_held_out_loss_stalls(tmp_path: Path, demos: list[Episode]) -> None:
    config = TrainerConfig(bc_max_epochs=500, bc_patience_epochs=3, bc_learning_rate=0.05)
    result = PolicyTrainer(tiny_policy_config(), config, tmp_path).train_bc(demos)
    assert result.epochs_run < 500
    assert result.epochs_run == result.best_epoch + 1 + 3


def test_bc_holds_out_the_configured_fraction(tmp_path: Path, demos: list[Episode]) -> None:
    result = PolicyTrainer(tiny_policy_config(), FAST, tmp_path).train_bc(demos)
    assert (result.train_size, result.val_size) == (10, 2)


def test_sample_returns_actions_in_range_with_float_log_probs(tmp_path: Path, bc_checkpoint: Path) -> None:
    trainer = _trainer(tmp_path, bc_checkpoint)
    sample = trainer.policy.sample(render("drawer", np.random.default_rng(0)))
    assert len(sample.types) == 2
    assert all(isinstance(t, PrimitiveType) for t in sample.types)
    assert all(-1.0 <= v <= 1.0 for v in (*sample.grasp_offset, *sample.params))
    assert isinstance(sample.log_prob_types, float)
    assert isinstance(sample.log_prob_continuous, float)
    assert sample.log_prob == sample.log_prob_types + sample.log_prob_continuous
    assert sample.policy_version == 0


def test_sampled_log_density_is_what_the_update_computes_for_the_stored_action(tmp_path: Path) -> None:
    # Means far outside atanh(1 - eps) = 3.8 saturate the actions to +-1: the recorded log-density must
    # still be the one the update differentiates for that stored action, not the Jacobian of a pre-tanh
    # value the record cannot hold.
    trainer = PolicyTrainer(tiny_policy_config(), FAST, tmp_path)
    head = trainer.policy.network.conditional[-1]
    assert isinstance(head, torch.nn.Linear)
    with torch.no_grad():
        head.weight.zero_()
        head.bias.copy_(torch.tensor([60.0, -0.3, -40.0, 0.2, 25.0]))
    image = render("knob", np.random.default_rng(0))
    sample = trainer.policy.sample(image, seed=4)
    assert sample.grasp_offset[0] == 1.0
    assert sample.grasp_offset[2] == -1.0
    trial = OnlineTrial(
        image_rgb=image,
        image_depth_m=None,
        types=sample.types,
        grasp_offset=sample.grasp_offset,
        params=sample.params,
        reward=1.0,
    )
    batch, _ = trials_to_batch([trial], tiny_policy_config())
    with torch.no_grad():
        _, lp_types, lp_cont = trainer.policy.log_probs(batch)
    assert sample.log_prob_continuous == pytest.approx(float(lp_cont[0]), rel=1e-4)
    assert sample.log_prob_types == pytest.approx(float(lp_types[0]), rel=1e-5)


def test_sample_accepts_camera_sized_rgbd_images(tmp_path: Path) -> None:
    config = dataclasses.replace(tiny_policy_config(), use_depth=True)
    trainer = PolicyTrainer(config, FAST, tmp_path)
    rgb = np.zeros((480, 640, 3), np.uint8)
    depth = np.full((480, 640), 1.5, np.float32)
    assert len(trainer.policy.sample(rgb, depth).params) == 2


def test_same_seed_same_bc_policy(tmp_path: Path, demos: list[Episode]) -> None:
    a = PolicyTrainer(tiny_policy_config(), FAST, tmp_path / "a")
    b = PolicyTrainer(tiny_policy_config(), FAST, tmp_path / "b")
    a.train_bc(demos)
    b.train_bc(demos)
    image = render("lever", np.random.default_rng(5))
    assert a.policy.sample(image, seed=2) == b.policy.sample(image, seed=2)


def test_the_update_steps_on_online_plus_alpha_times_offline_loss(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    # One plain SGD step, so the new weights are w - lr * grad L and the test sees which loss was
    # stepped on (the reported loss value alone would not show a wrong backward).
    offline = demos[:5]  # as many as the online trials: the draw is all of them, whose mean is order-free
    changes = {
        "online_optimizer": "sgd",
        "online_learning_rate": 0.05,
        "online_gradient_steps": 1,
        "grad_clip_norm": None,  # the unclipped step; clipping has its own test below
        "online_train_encoder": True,  # the paper's update: every weight, the whole action blamed
        "online_trip_credit": "joint",
    }
    trainer = _trainer(tmp_path / "run", bc_checkpoint, alpha=0.3, **changes)
    trials = _trials(trainer, 5)
    reference = _trainer(tmp_path / "reference", bc_checkpoint)
    net = reference.policy.network
    net.train()
    online, rewards = trials_to_batch(trials, tiny_policy_config())
    _, lp_types, lp_cont = reference.policy.log_probs(online)
    logits, _, lp_cont_off = reference.policy.log_probs(episodes_to_batch(offline, tiny_policy_config()))
    offline_types = episodes_to_batch(offline, tiny_policy_config()).types
    loss = reinforce_loss(lp_types, lp_cont, rewards) + 0.3 * bc_loss(
        categorical_log_prob(logits, offline_types), lp_cont_off
    )
    loss.backward()  # type: ignore[no-untyped-call]
    expected = {name: p.detach() - 0.05 * p.grad for name, p in net.named_parameters() if p.grad is not None}

    trainer.online_update(trials, offline)
    for name, p in trainer.policy.network.named_parameters():
        torch.testing.assert_close(p.detach(), expected[name], rtol=1e-4, atol=1e-6, msg=name)


def test_gradient_clipping_bounds_the_size_of_an_online_step(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    # One plain SGD step moves the weights by lr * g; clipped, |g| <= grad_clip_norm.
    clip, lr = 1e-3, 0.05
    changes = {"online_optimizer": "sgd", "online_learning_rate": lr, "online_gradient_steps": 1}
    trainer = _trainer(tmp_path / "run", bc_checkpoint, grad_clip_norm=clip, **changes)
    before = [p.detach().clone() for p in trainer.policy.network.parameters()]
    trainer.online_update(_trials(trainer, 5), demos[:5])
    step = torch.sqrt(
        sum(
            ((p.detach() - b) ** 2).sum()
            for p, b in zip(trainer.policy.network.parameters(), before, strict=True)
        )
    )
    assert 0.0 < float(step) <= lr * clip * (1 + 1e-4)


def test_an_update_without_the_encoder_leaves_it_as_bc_trained_it_and_fits_the_heads(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    trainer = _trainer(tmp_path / "run", bc_checkpoint, online_train_encoder=False)
    net = trainer.policy.network
    encoder_before = {k: v.clone() for k, v in net.encoder.state_dict().items()}
    heads_before = [p.detach().clone() for p in net.classifier.parameters()]
    trainer.online_update(_trials(trainer, 5), demos[:5])
    assert all(torch.equal(net.encoder.state_dict()[k], v) for k, v in encoder_before.items())
    assert any(
        not torch.equal(p.detach(), b) for p, b in zip(net.classifier.parameters(), heads_before, strict=True)
    )


def _joint_log_prob(trainer: PolicyTrainer, trials: list[OnlineTrial]) -> torch.Tensor:
    batch, _ = trials_to_batch(trials, trainer.policy_config)
    with torch.no_grad():
        _, lp_types, lp_cont = trainer.policy.log_probs(batch)
    return lp_types + lp_cont


@pytest.mark.parametrize("clip", [None, 0.2])
def test_the_ratio_clip_stops_an_all_tripped_batch_from_pushing_its_samples_away_without_bound(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode], clip: float | None
) -> None:
    # Every trial tripped (R = -1): plain REINFORCE lowers each sample's probability for as long as it
    # steps (60 clipped SGD steps: to 0.1 % - 5 %); the clipped surrogate stops a sample once
    # pi / pi_old < 1 - eps (0.72-0.79: the other samples' pushes on shared weights go on a little).
    trainer = _trainer(
        tmp_path / "run",
        bc_checkpoint,
        online_optimizer="sgd",
        online_learning_rate=0.01,
        online_gradient_steps=60,
        alpha=0.0,
        online_clip_low=clip,
    )
    trials = [dataclasses.replace(t, reward=-1.0) for t in _trials(trainer, 5)]
    before = _joint_log_prob(trainer, trials)
    trainer.online_update(trials, demos)
    ratio = torch.exp(_joint_log_prob(trainer, trials) - before)
    if clip is None:
        assert float(ratio.max()) < 0.2  # pushed far down
    else:
        assert float(ratio.max()) < 1.0  # every sample was made less likely...
        assert float(ratio.min()) > 0.65  # ...and none much beyond the clip's 0.8


@pytest.mark.parametrize("imitation", [0.0, 1.0])
def test_success_imitation_lifts_a_success_past_what_the_ratio_clip_allows(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode], imitation: float
) -> None:
    # One success among misses under the default clip (pi / pi_old <= 2), over 60 steps: the clipped
    # surrogate stops pulling at twice its probability (the shared weights carry it to about 3x);
    # cloning it goes on (about 12x). Over the default 10 steps Adam's step size, not the clip, holds
    # both near 2x.
    trainer = _trainer(
        tmp_path / "run",
        bc_checkpoint,
        online_gradient_steps=60,
        online_clip_low=0.5,
        online_clip_high=1.0,
        alpha=0.0,
        online_success_imitation=imitation,
    )
    trials = [dataclasses.replace(t, reward=float(i == 0)) for i, t in enumerate(_trials(trainer, 5))]
    before = _joint_log_prob(trainer, trials[:1])
    trainer.online_update(trials, demos)
    ratio = float(torch.exp(_joint_log_prob(trainer, trials[:1]) - before).item())
    if imitation:
        assert ratio > 6.0, ratio
    else:
        assert ratio < 4.0, ratio


def test_the_ratio_clip_is_on_by_default_and_validated() -> None:
    assert (TrainerConfig().online_clip_low, TrainerConfig().online_clip_high) == (0.5, 1.0)
    with pytest.raises(ValueError, match="online_clip_low"):
        TrainerConfig(online_clip_low=1.0)
    with pytest.raises(ValueError, match="online_clip_high"):
        TrainerConfig(online_clip_high=0.0)


def _type_probabilities(trainer: PolicyTrainer, trials: list[OnlineTrial]) -> torch.Tensor:
    batch, _ = trials_to_batch(trials, trainer.policy_config)
    with torch.no_grad():
        logits, _, _ = trainer.policy.distribution(batch)
    return torch.softmax(logits, -1).gather(-1, batch.types.unsqueeze(-1)).squeeze(-1)


def test_tripped_step_credit_leaves_the_types_and_the_untripped_choices_alone(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    # Every trial tripped in its first primitive: only c_1's density is pushed down. With the encoder
    # fixed and no BC term, the type classifier and the grasp offset's spread get no gradient at all.
    trainer = _trainer(
        tmp_path / "run",
        bc_checkpoint,
        online_trip_credit="tripped_step",
        online_train_encoder=False,
        online_learning_rate=1e-2,
        online_std_learning_rate=0.1,
        alpha=0.0,
    )
    net = trainer.policy.network
    trials = [dataclasses.replace(t, reward=-1.0, tripped_step=1) for t in _trials(trainer, 5)]
    types_before = _type_probabilities(trainer, trials)
    grasp_std_before = net.grasp_log_std().detach().clone()
    param_std_before = net.param_log_std().detach().clone()
    trainer.online_update(trials, demos)
    assert torch.equal(_type_probabilities(trainer, trials), types_before)
    assert torch.equal(net.grasp_log_std().detach(), grasp_std_before)
    assert not torch.equal(net.param_log_std().detach(), param_std_before)


def test_the_std_learning_rate_lets_an_update_move_the_exploration(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    moved = {}
    for std_lr in (None, 0.1):
        trainer = _trainer(tmp_path / f"run-{std_lr}", bc_checkpoint, online_std_learning_rate=std_lr)
        net = trainer.policy.network
        before = net.param_log_std().detach().clone()
        trials = [dataclasses.replace(t, reward=-1.0) for t in _trials(trainer, 5)]
        trainer.online_update(trials, demos)
        moved[std_lr] = float((net.param_log_std().detach() - before).abs().max())
    assert moved[0.1] > 20 * moved[None]  # 3 Adam steps at 0.1 against 1e-3
    with pytest.raises(ValueError, match="online_std_learning_rate"):
        TrainerConfig(online_std_learning_rate=0.0)


def test_a_trip_is_credited_to_the_step_that_tripped_by_default_and_the_credit_is_validated() -> None:
    assert TrainerConfig().online_trip_credit == "tripped_step"
    with pytest.raises(ValueError, match="online_trip_credit"):
        TrainerConfig(online_trip_credit="types")  # type: ignore[arg-type]


def _weights(trainer: PolicyTrainer) -> list[torch.Tensor]:
    return [p.detach().clone() for p in trainer.policy.network.parameters()]


def test_an_update_without_signal_is_the_bc_term_alone(
    tmp_path: Path, bc_checkpoint: Path, demos: list[Episode]
) -> None:
    trainer = _trainer(tmp_path / "run", bc_checkpoint)
    trials = [dataclasses.replace(t, reward=0.0) for t in _trials(trainer, 4)]
    before = _weights(trainer)
    result = trainer.online_update(trials, demos)
    assert len(result.steps) == 3
    assert {s.loss_online for s in result.steps} == {0.0}
    assert not all(torch.equal(a, b) for a, b in zip(_weights(trainer), before, strict=True))


def test_a_metrics_file_of_an_older_version_is_rewritten_under_the_current_header(tmp_path: Path) -> None:
    path = tmp_path / "metrics.csv"
    old_columns = [c for c in METRICS_COLUMNS if c not in ("kl", "type_kl")]
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(old_columns)
        writer.writerow(["1" if c == "time_ns" else "bc" if c == "phase" else "0.5" for c in old_columns])
    MetricsLog(path).write(phase="online", version=1, step=0, kl=0.25)
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == METRICS_COLUMNS
    assert (rows[0]["phase"], rows[0]["loss"], rows[0]["kl"]) == ("bc", "0.5", "")  # kept; new column empty
    assert (rows[1]["phase"], rows[1]["kl"]) == ("online", "0.25")


def test_a_metrics_file_with_columns_this_version_lacks_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "metrics.csv"
    path.write_text("time_ns,phase,future_column\n1,bc,3\n")
    with pytest.raises(DataError, match="future_column"):
        MetricsLog(path).write(phase="bc", version=0, step=1)
    assert path.read_text() == "time_ns,phase,future_column\n1,bc,3\n"  # untouched
