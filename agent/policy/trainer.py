"""Behaviour cloning and the online fine-tuning update, with versioned checkpoints and a metrics CSV.

Version 0 is the BC checkpoint; every `online_update` writes version k + 1 beside it. A run folder
holds `checkpoints/` and `metrics.csv`; opening a folder that has checkpoints resumes at the latest.
"""

from __future__ import annotations

import copy
import csv
import io
import logging
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agent.episodes import Episode
from agent.errors import DataError, NonFiniteUpdateError
from agent.policy.checkpoints import (
    CheckpointStore,
    architecture_mapping,
    read_checkpoint,
    write_checkpoint,
)
from agent.policy.config import PolicyConfig, TrainerConfig, plain_mapping
from agent.policy.dataset import (
    Batch,
    OnlineTrial,
    episodes_to_batch,
    random_shift,
    trials_to_batch,
    trip_credit_masks,
)
from agent.policy.distributions import categorical_entropy
from agent.policy.losses import (
    bc_loss,
    clipped_surrogate_loss,
    finetune_loss,
    reinforce_loss,
    reward_advantage,
    smoothed_action_log_likelihood,
    smoothed_type_log_likelihood,
    success_imitation_loss,
)
from agent.policy.optimizers import EagerAdam, EagerSGD
from agent.policy.policy import Policy
from agent.storage import atomic_write_bytes

log = logging.getLogger(__name__)

METRICS_COLUMNS = (
    "time_ns",
    "phase",
    "version",
    "step",
    "loss",
    "loss_online",
    "loss_offline",
    "val_loss",
    "mean_reward",
    "type_entropy",
    "grasp_std",
    "param_std",
    # Written by the trust region that docs/experiments.md records as left off; kept so that a run
    # folder written with them resumes (a file with columns not listed here is refused).
    "kl",
    "type_kl",
)


class MetricsLog:
    """Append-only CSV of training metrics, one row per BC epoch or online gradient step, flushed per row.

    A file written by an older version with fewer columns is rewritten once under today's header (its
    rows keep their values, the new columns stay empty), so a resumed run's rows line up with it.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._header_checked = False

    def write(self, **values: float | int | str | None) -> None:
        unknown = set(values) - set(METRICS_COLUMNS)
        if unknown:
            raise ValueError(f"unknown metrics columns {sorted(unknown)}")
        new = not self.path.exists() or self.path.stat().st_size == 0
        if not new and not self._header_checked:
            self._upgrade_header()
        self._header_checked = True
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self.path.open("a", newline="") as f:
            writer = csv.writer(f)
            if new:
                writer.writerow(METRICS_COLUMNS)
            row = {"time_ns": time.time_ns(), **values}
            writer.writerow(["" if row.get(c) is None else row[c] for c in METRICS_COLUMNS])

    def _upgrade_header(self) -> None:
        with self.path.open(newline="") as f:
            reader = csv.DictReader(f)
            header = tuple(reader.fieldnames or ())
            if header == METRICS_COLUMNS:
                return
            rows = list(reader)
        dropped = set(header) - set(METRICS_COLUMNS)
        if dropped:  # a newer version's file, or not ours: never drop its data
            raise DataError(f"{self.path}: columns {sorted(dropped)} are not this version's metrics")
        out = io.StringIO()
        writer = csv.DictWriter(out, fieldnames=METRICS_COLUMNS, restval="", lineterminator="\r\n")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write_bytes(self.path, out.getvalue().encode())
        log.info("%s: rewritten under the current metrics header (%d rows)", self.path, len(rows))


@dataclass(frozen=True, kw_only=True)
class BCResult:
    version: int
    checkpoint: Path
    epochs_run: int
    best_epoch: int
    best_val_loss: float
    train_size: int
    val_size: int


@dataclass(frozen=True, kw_only=True)
class UpdateStep:
    loss: float
    loss_online: float
    loss_offline: float
    online_batch_size: int
    offline_batch_size: int


@dataclass(frozen=True, kw_only=True)
class UpdateResult:
    version: int
    checkpoint: Path | None  # None when the caller asked not to save
    mean_reward: float
    steps: tuple[UpdateStep, ...]


class PolicyTrainer:
    """Owns the policy, its optimisers, the run folder's checkpoints and metrics.

    `run_dir` with checkpoints: resume at the latest version (a corrupt latest file is an error,
    never skipped). Otherwise `init_checkpoint` (e.g. the BC checkpoint of another run) is loaded and
    copied in under its own version; otherwise the policy starts untrained (version -1).
    """

    def __init__(
        self,
        policy_config: PolicyConfig,
        trainer_config: TrainerConfig,
        run_dir: Path,
        *,
        init_checkpoint: Path | None = None,
    ) -> None:
        self.policy_config = policy_config
        self.config = trainer_config
        self.run_dir = run_dir
        self.store = CheckpointStore(run_dir / "checkpoints")
        self.metrics = MetricsLog(run_dir / "metrics.csv")
        latest = self.store.latest_version()
        resuming = latest is not None or init_checkpoint is not None
        self.policy = Policy(policy_config, seed=trainer_config.seed, load_pretrained=not resuming)
        self._online_optimizer: torch.optim.Optimizer | None = None
        self._last_kind = "init"
        self._last_extra: dict[str, float | int | str] = {}
        if latest is not None:
            self._restore(self.store.read(latest, policy_config))
            log.info("resumed policy version %d from %s", latest, self.store.folder)
        elif init_checkpoint is not None:
            payload = read_checkpoint(init_checkpoint, policy_config)
            self._restore(payload)
            self.store.write(payload)  # keep the starting point in this run, under its own version
            log.info("started from %s (version %d)", init_checkpoint, self.version)

    @property
    def version(self) -> int:
        return self.policy.version

    # --- behaviour cloning --------------------------------------------------------------------------------

    def train_bc(self, episodes: Sequence[Episode]) -> BCResult:
        """Maximise `log pi_phi(C | I) + log pi_theta(g, c | C, I)` on a split of `episodes`, stop early on
        the held-out loss, keep the best weights and write them as version 0."""
        if self.store.latest_version() is not None:
            raise DataError(f"{self.store.folder}: already has checkpoints; BC would not overwrite them")
        cfg = self.config
        if len(episodes) < 2:
            raise DataError(f"BC needs at least 2 demonstrations (train and held-out), got {len(episodes)}")
        rng = np.random.default_rng(cfg.seed)
        order = rng.permutation(len(episodes))
        n_val = min(len(episodes) - 1, max(1, round(cfg.bc_holdout_fraction * len(episodes))))
        val = episodes_to_batch([episodes[i] for i in order[:n_val]], self.policy_config)
        train = episodes_to_batch([episodes[i] for i in order[n_val:]], self.policy_config)
        net = self.policy.network
        optimizer = EagerAdam(net.parameters(), lr=cfg.bc_learning_rate, weight_decay=cfg.bc_weight_decay)
        generator = torch.Generator().manual_seed(cfg.seed)
        best_loss, best_epoch, best_state = math.inf, -1, copy.deepcopy(net.state_dict())
        epoch = 0
        for epoch in range(cfg.bc_max_epochs):
            net.train()
            order_t = torch.randperm(len(train), generator=generator)
            train_losses = []
            for start in range(0, len(train), cfg.bc_batch_size):
                idx = order_t[start : start + cfg.bc_batch_size]
                images = random_shift(train.images[idx], cfg.bc_random_shift_px, generator)
                batch = Batch(images=images, types=train.types[idx], actions=train.actions[idx])
                loss = self._offline_loss(batch, cfg.bc_label_smoothing, cfg.bc_direction_smoothing)
                optimizer.zero_grad()
                loss.backward()  # type: ignore[no-untyped-call]
                self._clip_gradients()
                optimizer.step()
                train_losses.append(loss.item())
            val_loss = self._evaluate_bc(val)
            self.metrics.write(
                phase="bc", version=0, step=epoch, loss=float(np.mean(train_losses)), val_loss=val_loss
            )
            if val_loss < best_loss:
                best_loss, best_epoch, best_state = val_loss, epoch, copy.deepcopy(net.state_dict())
            elif epoch - best_epoch >= cfg.bc_patience_epochs:
                break
        net.load_state_dict(best_state)
        net.eval()
        self.policy.version = 0
        path = self._save(kind="bc", extra={"best_val_loss": best_loss, "best_epoch": best_epoch})
        log.info("BC: %d epochs, best held-out loss %.4f at epoch %d", epoch + 1, best_loss, best_epoch)
        return BCResult(
            version=0,
            checkpoint=path,
            epochs_run=epoch + 1,
            best_epoch=best_epoch,
            best_val_loss=best_loss,
            train_size=len(train),
            val_size=len(val),
        )

    @torch.no_grad()
    def _evaluate_bc(self, batch: Batch) -> float:
        self.policy.network.eval()
        return float(self._offline_loss(batch, 0.0, 0.0))

    def _offline_loss(self, batch: Batch, smoothing: float, direction_smoothing: float) -> torch.Tensor:
        """BC's `-mean log pi` on `batch`, with label smoothing on the types and on the signs."""
        mirror = direction_smoothing > 0 and self.policy_config.direction_heads
        logits, _, lp_dims, lp_mirrored = self.policy.log_prob_terms_with_mirror(batch, mirror=mirror)
        type_ll = smoothed_type_log_likelihood(logits, batch.types.to(logits.device), smoothing)
        action_ll = smoothed_action_log_likelihood(
            lp_dims, lp_mirrored, direction_smoothing, self.policy_config.num_primitives
        )
        return bc_loss(type_ll, action_ll)

    # --- the online update ------------------------------------------------------------------------------

    def offline_batch_size(self, online_batch_size: int) -> int:
        """Equal to the online batch unless the config names a size (system.md: equal-sized batches)."""
        size = self.config.offline_batch_size
        return online_batch_size if size is None else size

    def online_update(
        self, online_trials: Sequence[OnlineTrial], offline_demos: Sequence[Episode], *, save: bool = True
    ) -> UpdateResult:
        """`online_gradient_steps` steps on `L = L_online + alpha * L_offline`, then write version k + 1
        into this run's checkpoints (unless `save` is False: a caller that keeps its own checkpoints).

        Nothing non-finite is kept: a loss, a gradient (after the clip) or a weight that is NaN or inf,
        or an optimiser state or a policy output on the online batch that is after the last step, raises
        `NonFiniteUpdateError` with the weights and optimiser state of version k put back, no version
        written and one `online_refused` row in the metrics instead of the update's steps.

        The online batch is every trial of the iteration; each step draws a fresh offline batch of demos
        (without replacement where there are enough). The draw is seeded by (seed, version), so a rerun
        after a crash mid-update gives the same new version.
        """
        if self.version < 0:
            raise DataError("online_update needs a trained policy (the BC checkpoint, version 0)")
        cfg = self.config
        online, rewards = trials_to_batch(online_trials, self.policy_config)
        rewards = rewards.to(self.policy.device)
        credit = tuple(
            m.to(self.policy.device)
            for m in trip_credit_masks(
                online_trials, cfg.online_trip_credit, self.policy_config.num_primitives
            )
        )
        advantage = reward_advantage(rewards, cfg.reward_baseline)
        n_offline = self.offline_batch_size(len(online)) if cfg.alpha > 0 else 0
        if n_offline > 0 and not offline_demos:
            raise DataError("online_update: alpha > 0 needs offline demonstrations")
        rng = np.random.default_rng([cfg.seed, self.version + 1])
        cache: dict[int, Batch] = {}
        before_update = self._snapshot()  # what a refused (non-finite) update puts back
        optimizer = self._optimizer()
        net = self.policy.network
        clipped = cfg.online_clip_low is not None or cfg.online_clip_high is not None
        old_log_prob = self._joint_log_prob(online, credit) if clipped else None
        net.train()
        steps = []
        rows: list[dict[str, Any]] = []  # metrics, written once the update is kept
        try:
            for step in range(cfg.online_gradient_steps):
                lp_types, lp_cont = self._credited_log_probs(online, credit)
                if old_log_prob is None:
                    loss_online = reinforce_loss(lp_types, lp_cont, advantage)
                else:
                    loss_online = clipped_surrogate_loss(
                        lp_types + lp_cont,
                        old_log_prob,
                        advantage,
                        clip_low=cfg.online_clip_low,
                        clip_high=cfg.online_clip_high,
                    )
                if n_offline > 0:
                    picks = rng.choice(len(offline_demos), n_offline, replace=n_offline > len(offline_demos))
                    offline = _stack([self._demo_batch(cache, offline_demos, int(i)) for i in picks])
                    loss_offline = self._offline_loss(
                        offline, cfg.bc_label_smoothing, cfg.bc_direction_smoothing
                    )
                else:
                    loss_offline = torch.zeros((), device=self.policy.device)
                loss = finetune_loss(loss_online, loss_offline, cfg.alpha)
                if cfg.online_success_imitation > 0.0:
                    loss = loss + cfg.online_success_imitation * success_imitation_loss(
                        lp_types + lp_cont, rewards
                    )
                if not math.isfinite(loss.item()):
                    raise NonFiniteUpdateError(f"the loss is {loss.item()}")
                optimizer.zero_grad()
                loss.backward()  # type: ignore[no-untyped-call]
                if not cfg.online_train_encoder:
                    for p in net.encoder.parameters():
                        p.grad = None  # Adam and SGD leave a parameter without a gradient as it is
                self._clip_gradients()
                bad = _non_finite((n, p.grad) for n, p in net.named_parameters() if p.grad is not None)
                if bad:
                    raise NonFiniteUpdateError(f"non-finite gradients of {_names(bad)}")
                optimizer.step()
                bad = _non_finite(net.named_parameters())
                if bad:
                    raise NonFiniteUpdateError(f"non-finite weights in {_names(bad)} after the step")
                steps.append(
                    UpdateStep(
                        loss=loss.item(),
                        loss_online=loss_online.item(),
                        loss_offline=loss_offline.item(),
                        online_batch_size=len(online),
                        offline_batch_size=n_offline,
                    )
                )
                rows.append(
                    dict(
                        phase="online",
                        version=self.version + 1,
                        step=step,
                        loss=loss.item(),
                        loss_online=loss_online.item(),
                        loss_offline=loss_offline.item(),
                        mean_reward=float(rewards.mean()),
                        **self._exploration_stats(online),
                    )
                )
            self._require_finite_result(online)
        except NonFiniteUpdateError as err:
            net.eval()
            self._restore_snapshot(before_update)
            self.metrics.write(
                phase="online_refused",
                version=self.version + 1,
                step=len(steps),
                mean_reward=float(rewards.mean()),
            )
            refused = NonFiniteUpdateError(
                f"online update to version {self.version + 1} refused after {len(steps)} of "
                f"{cfg.online_gradient_steps} gradient steps: {err}; version {self.version} stays current"
            )
            log.error("%s", refused)
            raise refused from err
        for row in rows:
            self.metrics.write(**row)
        net.eval()
        return self._finish_update(tuple(steps), float(rewards.mean()), save=save)

    def _snapshot(self) -> tuple[dict[str, torch.Tensor], dict[str, Any] | None]:
        """The weights and the online optimiser's state (None before its first update), copied."""
        optimizer = self._online_optimizer
        state = None if optimizer is None else copy.deepcopy(optimizer.state_dict())
        return copy.deepcopy(self.policy.network.state_dict()), state

    def _restore_snapshot(self, snapshot: tuple[dict[str, torch.Tensor], dict[str, Any] | None]) -> None:
        weights, optimizer_state = snapshot
        self.policy.network.load_state_dict(weights)
        if optimizer_state is None:
            self._online_optimizer = None  # as a resume from the previous version would have it
        else:
            self._optimizer().load_state_dict(optimizer_state)

    @torch.no_grad()
    def _require_finite_result(self, online: Batch) -> None:
        """`NonFiniteUpdateError` unless the optimiser's state and the policy's distribution on the
        online batch are finite: finite but huge weights (a step of 1e30) can still give NaN outputs."""
        net = self.policy.network
        names = {id(p): n for n, p in net.named_parameters()}
        optimizer = self._optimizer()
        bad = _non_finite(
            (f"{names.get(id(p), '?')}.{key}", value)
            for p, state in optimizer.state.items()
            for key, value in state.items()
            if isinstance(value, torch.Tensor)
        )
        if bad:
            raise NonFiniteUpdateError(f"non-finite optimiser state {_names(bad)}")
        net.eval()
        outputs = dict(zip(("type logits", "mean", "log std"), self.policy.distribution(online), strict=True))
        bad = _non_finite(outputs.items())
        if bad:
            raise NonFiniteUpdateError(
                f"the updated policy's {_names(bad)} on the online batch are not finite"
            )

    def _finish_update(
        self, steps: tuple[UpdateStep, ...], mean_reward: float, *, save: bool
    ) -> UpdateResult:
        """Advance to version k + 1 and write it unless `save` is False."""
        self.policy.version += 1
        extra: dict[str, float | int | str] = {"mean_reward": mean_reward}
        path = self._save(kind="online", extra=extra) if save else None
        self._last_kind, self._last_extra = "online", extra
        return UpdateResult(version=self.version, checkpoint=path, mean_reward=mean_reward, steps=steps)

    def _credited_log_probs(
        self, batch: Batch, credit: Sequence[torch.Tensor]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """`(log pi_phi, log pi_theta)` summed over the terms each sample's reward is credited to
        (`trip_credit_masks`; every term under "joint")."""
        type_mask, action_mask = credit
        _, lp_steps, lp_dims = self.policy.log_prob_terms(batch)
        return (lp_steps * type_mask).sum(dim=-1), (lp_dims * action_mask).sum(dim=-1)

    @torch.no_grad()
    def _joint_log_prob(self, batch: Batch, credit: Sequence[torch.Tensor]) -> torch.Tensor:
        """`log pi_old(C, g, c | I)` of each sample (its credited terms) as the update starts."""
        self.policy.network.eval()
        lp_types, lp_cont = self._credited_log_probs(batch, credit)
        return lp_types + lp_cont

    def _demo_batch(self, cache: dict[int, Batch], demos: Sequence[Episode], i: int) -> Batch:
        if i not in cache:
            cache[i] = episodes_to_batch([demos[i]], self.policy_config)
        return cache[i]

    def _optimizer(self) -> torch.optim.Optimizer:
        if self._online_optimizer is None:
            net = self.policy.network
            # one group unless asked: the saved optimizer state keeps its layout
            groups: list[dict[str, Any]] = [{"params": list(net.parameters())}]
            if self.config.online_std_learning_rate is not None:
                stds = [net.grasp_log_std_raw, net.param_log_std_raw]
                others = [p for p in net.parameters() if all(p is not s for s in stds)]
                groups = [{"params": others}, {"params": stds}]
            self._set_learning_rates(groups)
            if self.config.online_optimizer == "sgd":
                self._online_optimizer = EagerSGD(groups)
            else:
                self._online_optimizer = EagerAdam(groups)
        return self._online_optimizer

    def _set_learning_rates(self, groups: Sequence[dict[str, Any]]) -> None:
        """Give each parameter group of `_optimizer` its online step size from the config."""
        std_lr = self.config.online_std_learning_rate
        lr = self.config.online_learning_rate
        for group, group_lr in zip(groups, (lr,) if std_lr is None else (lr, std_lr), strict=True):
            group["lr"] = group_lr

    @torch.no_grad()
    def _exploration_stats(self, batch: Batch) -> dict[str, float]:
        net = self.policy.network
        logits = net.type_logits(net.features(batch.images.to(self.policy.device)))
        return {
            "type_entropy": float(categorical_entropy(logits).mean()),
            "grasp_std": float(net.grasp_log_std().exp().mean()),
            "param_std": float(net.param_log_std().exp().mean()),
        }

    def _clip_gradients(self) -> None:
        if self.config.grad_clip_norm is not None:
            torch.nn.utils.clip_grad_norm_(self.policy.network.parameters(), self.config.grad_clip_norm)

    # --- checkpoints ---------------------------------------------------------------------------------------

    def restore(self, path: Path) -> None:
        """Load exactly the checkpoint at `path` (weights, online optimiser, sampling stream, version)."""
        payload = read_checkpoint(path, self.policy_config)
        try:
            self._restore(payload)
        except DataError as err:
            raise DataError(f"{path}: {err}") from err

    def export(self, path: Path, *, overwrite: bool = False) -> None:
        """Write the current version to `path` atomically; `overwrite` lets a redone update replace a
        file of the same version (the adaptation loop's contract), otherwise an existing file is an error."""
        write_checkpoint(
            path, self._payload(kind=self._last_kind, extra=self._last_extra), overwrite=overwrite
        )

    def _save(self, *, kind: str, extra: Mapping[str, float | int | str]) -> Path:
        self._last_kind, self._last_extra = kind, dict(extra)
        return self.store.write(self._payload(kind=kind, extra=extra))

    def _payload(self, *, kind: str, extra: Mapping[str, float | int | str]) -> dict[str, Any]:
        optimizer = None if self._online_optimizer is None else self._online_optimizer.state_dict()
        return {
            "version": self.version,
            "kind": kind,
            "created_ns": time.time_ns(),
            "policy_config": architecture_mapping(self.policy_config),
            "trainer_config": plain_mapping(self.config),
            "model": {k: v.detach().cpu() for k, v in self.policy.network.state_dict().items()},
            "online_optimizer": optimizer,
            "sampling_rng": self.policy._generator.get_state(),
            "metadata": dict(extra),
        }

    def _restore(self, payload: dict[str, Any]) -> None:
        try:
            self.policy.network.load_state_dict(payload["model"])
            version = int(payload["version"])
            self._online_optimizer = None
            if payload["online_optimizer"] is not None:
                optimizer = self._optimizer()
                optimizer.load_state_dict(payload["online_optimizer"])
                # the saved state carries the step sizes it ran with; a run resumed under another
                # config would otherwise go on with them, whatever the config says
                self._set_learning_rates(optimizer.param_groups)
            self.policy._generator.set_state(payload["sampling_rng"])
        except (RuntimeError, KeyError, TypeError, ValueError) as err:
            raise DataError(f"checkpoint does not fit this policy: {err}") from err
        self.policy.network.eval()
        self.policy.version = version
        self._last_kind = str(payload["kind"])
        metadata = payload.get("metadata")
        self._last_extra = dict(metadata) if isinstance(metadata, dict) else {}


def _non_finite(named: Iterable[tuple[str, torch.Tensor]]) -> list[str]:
    """The names of the tensors that hold a NaN or an inf."""
    return [name for name, tensor in named if not bool(torch.isfinite(tensor).all())]


def _names(names: Sequence[str], shown: int = 4) -> str:
    more = len(names) - shown
    return ", ".join(names[:shown]) + (f" and {more} more" if more > 0 else "")


def _stack(batches: Sequence[Batch]) -> Batch:
    return Batch(
        images=torch.cat([b.images for b in batches]),
        types=torch.cat([b.types for b in batches]),
        actions=torch.cat([b.actions for b in batches]),
    )
