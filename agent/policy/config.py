"""Typed settings of the policy networks and of the trainer (one frozen dataclass each)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

from agent.policy.objective_names import RewardBaseline, TripCredit

Device = Literal["cpu", "cuda"]


@dataclass(frozen=True, kw_only=True)
class PolicyConfig:
    """The networks pi_phi and pi_theta and how they run.

    Exploration after BC: the learnable log-stds (of the pre-tanh Gaussian) are soft-bounded,
    `log_std = lo + (hi - lo) * sigmoid(raw)`, so they always keep a gradient and never fall below `lo`.
    BC on consistent demos drives them towards `lo`. The floor for the primitive parameters (std 0.8
    before tanh) keeps samples of the opposite sign to a confident BC mean: for a mean of tanh(u) = 0.7
    (u = 0.87) P(u < 0) = 14 %, about 3 or 4 of 25 trials, which is what lets 5 x 5 trials flip a wrong
    direction (for a mean of 0.9, 3 %: demos far out at +-1 make a wrong sign hard to unlearn). The
    grasp offset's floor is lower (0.3): it refines a point rather than choosing a direction.
    Raising a floor widens exploration and lowers BC's success. On the harness (14 seeds, the table
    in TrainerConfig) a floor of 1.0 gave 87 % adapted from BC's 62 %, against 89 % from 65 %. On
    the synthetic bandit (tests/policy/bandit.py, test_bandit's online step with the default ratio clip,
    6 seeds, mean success BC -> after 5 x 5 trials; re-measured 2026-12-14, the earlier figures no
    longer reproduced) the floor gave:

    | param std floor (init) | noisy demos                 | a sign every demo gets wrong |
    |------------------------|-----------------------------|------------------------------|
    | 0.5 (0.7)              | 0.22 -> 0.54 (worst 0.15)   | 0.09 -> 0.37 (worst 0.05)    |
    | 0.7 (0.9)              | 0.27 -> 0.59 (worst 0.40)   | 0.13 -> 0.67 (worst 0.56)    |
    | 0.8 (1.0), the default | 0.30 -> 0.53 (worst 0.27)   | 0.14 -> 0.68 (worst 0.54)    |
    | 0.9 (1.1)              | 0.29 -> 0.53 (worst 0.39)   | 0.16 -> 0.74 (worst 0.57)    |

    Plain REINFORCE (no ratio clip) at the default floor gives 0.63 and 0.77 there.
    """

    image_size_px: int = 96  # square policy input; camera images are resized to it
    use_depth: bool = True  # RGB-D input (a missing depth image reads as all zeros, "no depth")
    depth_max_m: float = 4.0  # depth is scaled by 1 / depth_max_m and clipped to [0, 1]
    num_primitives: int = 2  # N, the number of constrained primitives per trajectory
    encoder_channels: tuple[int, ...] = (32, 64, 64, 128)  # one stride-2 conv per entry
    encoder_pool_cells: int = 3  # the last feature map is average-pooled to a cells x cells grid
    feature_dim: int = 128
    hidden_dim: int = 128
    pretrained_encoder_path: Path | None = None  # a local encoder state_dict; nothing is downloaded
    grasp_log_std_init: float = math.log(0.5)
    grasp_log_std_min: float = math.log(0.3)
    grasp_log_std_max: float = math.log(1.0)
    param_log_std_init: float = 0.0  # std 1
    param_log_std_min: float = math.log(0.8)
    param_log_std_max: float = math.log(1.5)
    action_clip_eps: float = 1e-3  # stored actions of +-1 are read as +-(1 - eps) before atanh
    device: Device = "cpu"
    num_threads: int = 1  # torch intra-op threads; the agent is one lightweight process

    def __post_init__(self) -> None:
        if self.image_size_px < 8:
            raise ValueError(f"image_size_px = {self.image_size_px}: expected >= 8")
        if not (math.isfinite(self.depth_max_m) and self.depth_max_m > 0):
            raise ValueError(f"depth_max_m = {self.depth_max_m}: expected a positive distance in m")
        if self.num_primitives < 1:
            raise ValueError(f"num_primitives = {self.num_primitives}: expected >= 1")
        if not self.encoder_channels or any(c < 1 for c in self.encoder_channels):
            raise ValueError(f"encoder_channels = {self.encoder_channels}: expected positive widths")
        if self.image_size_px >> len(self.encoder_channels) < 1:
            raise ValueError(
                f"encoder_channels: {len(self.encoder_channels)} stride-2 layers are too many for "
                f"image_size_px = {self.image_size_px}"
            )
        if self.encoder_pool_cells < 1 or self.feature_dim < 1 or self.hidden_dim < 1:
            raise ValueError("encoder_pool_cells, feature_dim and hidden_dim must be >= 1")
        for name in ("grasp", "param"):
            lo = getattr(self, f"{name}_log_std_min")
            init = getattr(self, f"{name}_log_std_init")
            hi = getattr(self, f"{name}_log_std_max")
            if not lo < init < hi:
                raise ValueError(
                    f"{name}_log_std_init = {init}: expected strictly between "
                    f"{name}_log_std_min = {lo} and {name}_log_std_max = {hi}"
                )
        if not 0.0 < self.action_clip_eps < 0.5:
            raise ValueError(f"action_clip_eps = {self.action_clip_eps}: expected in (0, 0.5)")
        if self.device not in get_args(Device):  # the TOML loader checks this; direct construction too
            raise ValueError(f"device = {self.device!r}: expected one of {get_args(Device)}")
        if self.num_threads < 1:
            raise ValueError(f"num_threads = {self.num_threads}: expected >= 1")

    @property
    def in_channels(self) -> int:
        return 4 if self.use_depth else 3

    @property
    def action_dim(self) -> int:
        """3 grasp-offset components followed by the N primitive parameters."""
        return 3 + self.num_primitives


@dataclass(frozen=True, kw_only=True)
class TrainerConfig:
    """Behaviour cloning and the online update.

    The online term is the paper's REINFORCE with PPO's ratio clip on both sides (`online_clip_low`
    0.5, `online_clip_high` 1.0): one update lowers a sample with a negative advantage to at most half
    its probability and raises one with a positive advantage to at most twice. Without it a batch of
    safety trips (R = -1) lowers log pi without bound: a replay of recorded first updates showed one
    update take p(type) from 1.00 to 0.00 and push the grasp offset's mean to the edge of its range;
    the iterations after sampled the wrong type or missed the handle and earned only zeros. A success
    pulled without bound overshot the same way (C2, seed 4: BC's 100 % -> 0 %, the grasp mean pulled
    to -0.8 of its range).

    Measured on the harness as `make demo` runs it (perception grasp targets with the nearest facing
    plane as the door, the object closed after trips: `owmm --config harness/experiments/perception.toml
    experiment reproduce --seed S`; 8 held-out objects, 5 x 5 trials; fresh demos and BC per seed;
    greedy evaluation, 5 trials per object; mean adapted success over the seeds named, BC last). The
    table's figures come from installs before constraints.txt; in the install it pins (2026-12-18) the
    default gives 86.5 % from BC's 60.4 % over seeds 0-3, 7, 20-27 (agent/loop/config.py, update_batch)
    and 92.5 % from BC's 70.0 % over fresh seeds 28-31 (see `online_train_encoder`):

    | online update                                  | 0-5 | 6-9 | 10-13 | 0-13 | 14-19 | worst seed |
    |------------------------------------------------|-----|-----|-------|------|-------|------------|
    | plain REINFORCE (the paper) (a)                | 80  | 69  |       |      |       | 62         |
    | clip low 0.5 only                              | 89  |     |       |      |       | 72         |
    | clip low 0.5 + type KL penalty 3               | 87  |     |       |      |       | 78         |
    | clip low 0.5, high 1.0 (default)               | 92  | 85  | 88    | 89   | 88    | 75         |
    | default + online_trip_credit = "tripped_step"  | 96  | 90  | 82    | 90   |       | 75         |
    | default + online_trip_credit = "executed"      | 91  | 84  | 82    | 86   |       | 75         |
    | default + online_std_learning_rate 0.05 (b)    |     |     |       |      |       | 72         |
    | default + PolicyConfig param std floor 1.0 (c) | 87  | 88  | 86    | 87   |       | 75         |
    | default + batch-mean baseline + skip (d)       | 88  |     |       |      |       | 75         |
    | default + skip + explore_growth 1.5 (d)        | 90  | 93  | 88    | 91   | 84    | 75         |
    | default + explore_growth 1.5 (e)               | 92  | 91  | 82    | 89   | 87    | 75         |
    | BC (greedy)                                    | 62  | 68  | 66    | 65   | 59    | 50         |

    Per seed, the default: 98 88 88 88 100 88 | 80 75 88 98 | 100 100 75 75 | 92 100 88 88 82 75, as
    results.txt rounds them; the table's means are of these and run up to 0.2 points high (unrounded, the
    default's 0-19 is 88.1 %). On seeds 20-27 (fresh demos and BC, run after every row was settled) the
    default gives 87.5 % (88 88 75 80 98 100 85 88) from BC's 61.6 %; 87.9 % over 0-27. BC label smoothing
    0.1 (`bc_label_smoothing`, BC retrained) gave 75 % at seeds 2, 7, 11 against the default's 88 % and was
    stopped there; the version a run hands on is `[adapt] deploy` (agent/loop/deploy.py). (a) seeds
    0-3 before the loop closed the object after a trip; a run that stopped (an arm jammed against the door
    after a trip in the grasp) counts as failing. (b) seeds 2, 6, 7, 12: 80 % against the default's 80 %; its
    metrics show sigma falling, not rising (a trip far from the mean pushes sigma down, and the BC term pulls
    it to the demos' spread), so a batch of trips still does not widen the search. (c) `param_log_std_min` 0
    (std 1) and `param_log_std_init` log 1.2, so BC is retrained: BC 62 % over 0-13; it gained most on the
    default's worst seeds (2, 6, 7, 12, 13: 88 % against 79 %) and lost on others (3, 4, 10, 11). The
    symmetric clip 0.2 gave 78 % at seed 0 (B2 learnt too slowly) and the type penalty alone 80 / 82 / 75 / 60
    % at seeds 0-3. The default was chosen on seeds 0-5, seeds 6-9 held out; the trip credits were built from
    the failures of seeds 0-9 and checked on 10-13, where "tripped_step" did worse (82 % against 88 %), so
    both stay off. (d) `online_skip_without_signal`; with the batch-mean baseline, stopped after seeds 0-8
    (86.5 % against the default's 88.1 %): pushing away from each zero-reward trial moved B2's grasp offset
    off its handle (seeds 4-6, 100/60/60 % -> 0 %). With exploration it fixed 7 of the default's 12 failed
    object runs, from which it was built (all four A1s), but lost on held-out seeds 14 and 15, the only two it
    ran (88, 80 against 92, 100): the BC-only update it skips also repairs a drifted policy (A2, seed 15: 100
    % against 40 %). (e) With `explore_max_scale` 2: 88.2 % over 0-19 against the default's 88.3 %. It did
    what it was built for: A1, whose sign BC samples in about 1 trial of 10, failed at 1 seed of 20 against 4,
    and safety trips fell from 389 to 358. But B1 and B2 failed in 15 object runs against 13, so the mean did
    not move, and it stays off. On seeds 20-27, run after that choice, it gave 90.0 % against the default's
    87.5 % (4 object runs at 0 % against 7); over 0-27 (unrounded) 88.6 % against 87.9 %: a paired gain of
    0.6 points with a standard error of 1.8. Seeds 14-19 have fresh demos and BC and were held out from every
    row they fill. Differences of a few points are noise here: an object's five greedy trials mostly all
    pass or all fail, so one object moves a seed by 12.5 points.

    What the default still fails: 12 of its 112 object runs open none of their five evaluation trials
    (4 more open 3 or 4): A1 (4 seeds) and B1 (6), whose lever or knob turns the other way from every
    demonstration, and B2 (seeds 12, 13), whose knob BC takes for a lever (UNLOCK, p = 0.9997). With
    R = -1 on every sample REINFORCE has no direction (E[R grad log pi] = 0 for a constant R), so the
    mean wanders and sigma stays put; the sign is found only when BC's own spread samples it and one of
    those trials succeeds. Zero rewards cannot correct a type that no sample tries, and the type
    classifier's probability on a test image can swing between types in one update (B1, seeds 6 and 7:
    ROTATE 0.99 -> OPEN, where every trial earns 0).

    Before the segmenter's fix (commit 5d6379b: 9 % of start frames had a wrong target), over seeds
    0-3, plain REINFORCE gave 49 -> 73 %; a KL trust region on the joint policy (0.3) or on pi_phi
    (0.05), a frozen encoder (also at lr 3e-3, 1e-2), an entropy bonus and separate encoders were no
    better on average (the first four stay as options, off). The step (Adam 1e-3, gradient norm clip
    1.0, alpha 0.1) was chosen on an older harness (seed 0, privileged targets, 4 x the noise): lr 1e-2
    or 3e-3 gave 50 -> 50 %, 1e-3 without the norm clip 68 %, alpha 0.5 75 %, this 80 %. On the
    synthetic bandit (tests/policy/bandit.py), lr 1e-2 with alpha 0.1 adapted fastest, and a reward
    baseline made it worse; the bandit tests pin that setting.
    """

    seed: int = 0
    # Behaviour cloning.
    bc_learning_rate: float = 1e-3
    bc_batch_size: int = 32
    bc_max_epochs: int = 300
    bc_patience_epochs: int = 20  # stop when the held-out loss has not improved for this many epochs
    bc_holdout_fraction: float = 0.2
    bc_weight_decay: float = 0.0
    bc_label_smoothing: float = 0.0  # 0 = the paper's plain log-likelihood; see smoothed_type_log_likelihood
    bc_random_shift_px: int = 4  # random-translation augmentation of BC images (0 = off)
    # The online update after each iteration: L = L_online + alpha * L_offline.
    online_optimizer: Literal["adam", "sgd"] = "adam"
    online_learning_rate: float = 1e-3
    # The step size of the learnable exploration (the log-std parameters of g and c) in the online
    # update; None = online_learning_rate. At 1e-3, 50 Adam steps move sigma by about 0.1 %: exploration
    # stays where BC left it. At 0.05 it moved, but down, not up (the table above, note b).
    online_std_learning_rate: float | None = None
    online_gradient_steps: int = 10
    alpha: float = 0.1
    offline_batch_size: int | None = None  # None = as many offline demos as online trials (the paper)
    reward_baseline: RewardBaseline = "none"
    grad_clip_norm: float | None = 1.0  # None = unclipped
    # Trust region of one online update: after each gradient step KL(pi_before || pi) is measured on the
    # online batch; a step that leaves the region is shrunk back into it and ends the update. The bound
    # is on the joint policy, on pi_phi (the type classifier) alone, or both. None = off (no better on
    # the harness before the segmenter's fix, see above; the ratio clip bounds each update instead).
    online_max_kl: float | None = None
    online_max_type_kl: float | None = None
    # False: online updates leave the image encoder as BC trained it and fit only the heads. On B1 (seed
    # 0) the last update, after two +1 trials of ROTATE, took p(ROTATE) from 0.99 to 0.00 through the
    # shared encoder; with it frozen p stayed 0.99. Over three seeds no better (before the segmenter's
    # fix), 10 safety trips per seed against 12-18. Frozen, with `online_trip_credit = "tripped_step"`
    # (pinned install, 2026-12-18): 92.5 % against the default's 86.5 % over seeds 0-3, 7, 20-27 on the
    # same BCs (paired +6.0 points, standard error 3.0; 194 safety trips against 264; B1 opened none of
    # its evaluation trials at 4 seeds against 7), but 91.2 % against 92.5 % on fresh seeds 28-31
    # (paired -1.2, standard error 4.8). Off: the rule set before the runs asked for no loss there.
    online_train_encoder: bool = True
    # PPO's clipped surrogate in place of the plain REINFORCE term (measured above): a sample with a
    # negative advantage stops pushing once pi / pi_old < 1 - online_clip_low, one with a positive
    # advantage stops pulling once pi / pi_old > 1 + online_clip_high; None leaves that side unclipped
    # (both None: the paper's plain REINFORCE).
    online_clip_low: float | None = 0.5
    online_clip_high: float | None = 1.0
    # Weight beta of a penalty beta * KL(pi_phi_before || pi_phi) on the online images: keeps the type
    # classifier where the update found it unless the rewards pull harder (0 = off; no better above).
    online_type_kl_weight: float = 0.0
    # What the R = -1 of a trial that a safety trip cut short is credited to: "joint", the whole
    # sampled action (the paper); "executed", the steps that ran; "tripped_step", only the continuous
    # choice of the step that tripped (g in the grasp, c_i in primitive i), never the types
    # (dataset.trip_credit_masks).
    online_trip_credit: TripCredit = "joint"
    # True: an update whose online advantages are all zero (every R = 0, or with a reward baseline every
    # R equal) takes no gradient step and writes version k + 1 with the weights of k. Without it such an
    # update is the BC term alone, which Adam (scale-free) applies at its full step whatever alpha is:
    # on B1 (seed 3) one iteration of zeros took the knob's turn from -0.68, where 8 trials had opened
    # it, back to BC's +0.29. Off, because that pull back to the demos helps as often: it repaired a
    # policy that had drifted (A2, seed 15: 100 % against 40 % skipped) and moved a wrong type (B1) as
    # often as a right one (the table above, note d).
    online_skip_without_signal: bool = False
    # Exploration that widens while an object keeps failing: after k consecutive online updates whose
    # batch held no success (no R > 0), trials are drawn with the type logits divided by s_k and the
    # primitive parameters' std multiplied by s_k, s_k = min(explore_max_scale, explore_growth^k); a
    # success sets k back to 0 (`Policy.sample`). 1.0 = off (the paper). It lets a sign that BC's
    # spread samples in 1 trial of 10 (A1: the lever turns the other way from every demo) be tried more
    # often; with R = -1 on every trial REINFORCE cannot widen the search by itself. Off: 1.5 (max 2)
    # fixed A1 (failed at 1 seed of 20 against 4) but not the mean (the table above, note e).
    explore_growth: float = 1.0
    explore_max_scale: float = 2.0

    def __post_init__(self) -> None:
        # NaN compares False with every bound, so each number is checked to be finite first
        for name in ("bc_learning_rate", "online_learning_rate"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value}: expected a finite number > 0")
        for name in ("bc_batch_size", "bc_max_epochs", "bc_patience_epochs", "online_gradient_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} = {getattr(self, name)}: expected >= 1")
        if not 0.0 < self.bc_holdout_fraction < 1.0:
            raise ValueError(f"bc_holdout_fraction = {self.bc_holdout_fraction}: expected in (0, 1)")
        for name in ("bc_weight_decay", "alpha", "online_type_kl_weight"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} = {value}: expected a finite number >= 0")
        if not 0.0 <= self.bc_label_smoothing < 1.0:
            raise ValueError(f"bc_label_smoothing = {self.bc_label_smoothing}: expected in [0, 1)")
        if self.bc_random_shift_px < 0:
            raise ValueError(f"bc_random_shift_px = {self.bc_random_shift_px}: expected >= 0")
        if self.offline_batch_size is not None and self.offline_batch_size < 0:
            raise ValueError(f"offline_batch_size = {self.offline_batch_size}: expected >= 0 or unset")
        for name in (
            "grad_clip_norm",
            "online_max_kl",
            "online_max_type_kl",
            "online_clip_high",
            "online_std_learning_rate",
        ):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value}: expected a finite number > 0 or unset")
        for name in ("explore_growth", "explore_max_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 1.0):
                raise ValueError(f"{name} = {value}: expected a finite number >= 1")
        if self.online_clip_low is not None and not 0.0 < self.online_clip_low < 1.0:
            raise ValueError(f"online_clip_low = {self.online_clip_low}: expected in (0, 1) or unset")
        # A misspelt mode would otherwise fall through to Adam / batch_normalise without a word.
        if self.online_optimizer not in ("adam", "sgd"):
            raise ValueError(f"online_optimizer = {self.online_optimizer!r}: expected 'adam' or 'sgd'")
        if self.reward_baseline not in get_args(RewardBaseline):
            raise ValueError(
                f"reward_baseline = {self.reward_baseline!r}: expected one of {get_args(RewardBaseline)}"
            )
        if self.online_trip_credit not in get_args(TripCredit):
            raise ValueError(
                f"online_trip_credit = {self.online_trip_credit!r}: expected one of {get_args(TripCredit)}"
            )


def plain_mapping(config: PolicyConfig | TrainerConfig) -> dict[str, Any]:
    """The config as plain values (tuples as lists, paths as strings) for a checkpoint.

    Written here rather than taken from `agent.config` so that importing the policy never imports the
    config package (which composes subsystems, the policy among them).
    """

    def plain(value: Any) -> Any:
        if isinstance(value, tuple):
            return [plain(v) for v in value]
        if isinstance(value, Path):
            return str(value)
        return value

    return {f.name: plain(getattr(config, f.name)) for f in dataclasses.fields(config)}
