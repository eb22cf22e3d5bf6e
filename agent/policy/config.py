"""Typed settings of the policy networks and of the trainer (one frozen dataclass each)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

from agent.policy.objective_names import RewardBaseline, TripCredit
from agent.ranges import bounded, check_ranges, positive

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
    Raising a floor widens exploration and lowers BC's success; how each floor did on the harness and
    on the synthetic bandit (tests/policy/bandit.py) is in docs/experiments.md.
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
    # The direction of each primitive (push or pull, cw or ccw), which BC's spread around a confident
    # mean seldom reaches (issue 19), as a choice of its own: c_i = s_i * sigmoid(u_i), a sign with
    # P(s_i = +1) = sigmoid(z_i(I, C)) times a magnitude, u_i the Gaussian's. BC leaves the other sign at
    # `TrainerConfig.bc_direction_smoothing`, where the update still has a gradient to move it. False:
    # the paper's tanh-squashed parameters (no sign of their own; the networks have no z).
    direction_heads: bool = False
    device: Device = "cpu"
    # torch's thread pools (process-wide, set when a `Policy` is built). One of each is the default for
    # the Jetson, whose 6 to 12 cores also serve the Ranger's 50 Hz stream, the xArm watchdog and the
    # cameras: at batch 1 on a 96 px image a second intra-op thread saves little and each pool adds
    # threads with their own memory. More intra-op threads change float reduction order, so seeded
    # results differ from the default's; the inter-op pool (torch.jit.fork) is never used by the agent.
    num_threads: int = 1  # intra-op threads (torch.set_num_threads)
    num_interop_threads: int = 1  # inter-op threads (torch.set_num_interop_threads)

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
        if self.num_interop_threads < 1:
            raise ValueError(f"num_interop_threads = {self.num_interop_threads}: expected >= 1")

    @property
    def in_channels(self) -> int:
        return 4 if self.use_depth else 3

    @property
    def action_dim(self) -> int:
        """3 grasp-offset components followed by the N primitive parameters."""
        return 3 + self.num_primitives


# Adam's and SGD's steps on these small networks diverge long before 0.1 (issue 20: a huge rate turned
# the weights NaN in one update); the defaults are 1e-3.
_LR = "a step size; these networks diverge long before 0.1"


@dataclass(frozen=True, kw_only=True)
class TrainerConfig:
    """Behaviour cloning and the online update.

    The online term is the paper's REINFORCE with PPO's ratio clip on both sides (`online_clip_low`
    0.5, `online_clip_high` 1.0): one update lowers a sample with a negative advantage to at most half
    its probability and raises one with a positive advantage to at most twice. Unclipped, one batch of
    safety trips (R = -1) lowers log pi without bound and can take a type's probability to zero. By
    default the update also fits only the heads (`online_train_encoder`) and blames a trip on the step
    that tripped (`online_trip_credit`), and the loop adds the run's earlier successes to each batch
    (`LoopConfig.update_batch`); the paper's update is `online_train_encoder = true`,
    `online_trip_credit = "joint"`, `update_batch = "iteration"` and both clips unset. Every option was
    measured on the harness; the figures, and the rules set before the runs that chose each default, are
    in docs/experiments.md.
    """

    seed: int = 0
    # Behaviour cloning.
    bc_learning_rate: float = positive(1e-3, 0.1, "", _LR)
    bc_batch_size: int = 32
    bc_max_epochs: int = 300
    bc_patience_epochs: int = 20  # stop when the held-out loss has not improved for this many epochs
    bc_holdout_fraction: float = 0.2
    bc_weight_decay: float = bounded(0.0, 0.0, 1.0, "", "a decay of 1 per step erases the weights")
    bc_label_smoothing: float = 0.0  # 0 = the paper's plain log-likelihood; see smoothed_type_log_likelihood
    # With `PolicyConfig.direction_heads`: the share of each demo's likelihood given to its mirror
    # (every parameter's sign flipped), so BC leaves the other direction at about this probability
    # instead of driving it to zero, where no reward could bring it back (smoothed_action_log_likelihood).
    bc_direction_smoothing: float = 0.0
    bc_random_shift_px: int = 4  # random-translation augmentation of BC images (0 = off)
    # The online update after each iteration: L = L_online + alpha * L_offline.
    online_optimizer: Literal["adam", "sgd"] = "adam"
    online_learning_rate: float = positive(1e-3, 0.1, "", _LR)
    # The step size of the learnable exploration (the log-std parameters of g and c) in the online
    # update; None = online_learning_rate. At the shared rate the online updates barely move sigma:
    # exploration stays where BC left it.
    online_std_learning_rate: float | None = positive(None, 0.1, "", _LR)
    online_gradient_steps: int = 10
    alpha: float = bounded(
        0.1, 0.0, 100.0, "", "a weight of the offline term; at 100 the online term is noise"
    )
    offline_batch_size: int | None = None  # None = as many offline demos as online trials (the paper)
    reward_baseline: RewardBaseline = "none"
    grad_clip_norm: float | None = positive(
        1.0, 1000.0, "", "a gradient norm; 1 is the default"
    )  # None = unclipped
    # False: online updates leave the image encoder as BC trained it and fit only the heads, so an
    # update on one object's few images cannot swing the type classifier through the shared encoder,
    # even after successes of the type it had right. True: every weight, as in the paper.
    online_train_encoder: bool = False
    # PPO's clipped surrogate in place of the plain REINFORCE term: a sample with a negative advantage
    # stops pushing once pi / pi_old < 1 - online_clip_low, one with a positive advantage stops pulling
    # once pi / pi_old > 1 + online_clip_high; None leaves that side unclipped (both None: the paper's
    # plain REINFORCE).
    online_clip_low: float | None = 0.5
    online_clip_high: float | None = positive(1.0, 10.0, "", "a ratio of at most 11 per update")
    # What the R = -1 of a trial that a safety trip cut short is credited to: "joint", the whole
    # sampled action (the paper); "executed", the steps that ran; "tripped_step", only the continuous
    # choice of the step that tripped (g in the grasp, c_i in primitive i), never the types
    # (dataset.trip_credit_masks). A trip says the motion hit something, not that the types were wrong:
    # blamed on the types, one early trip can flip a knob's ROTATE to UNLOCK.
    online_trip_credit: TripCredit = "tripped_step"
    # Weight of cloning the online batch's own successes (self-imitation, `success_imitation_loss`):
    # L += w * mean over R > 0 of -log pi(a | I), with no ratio clip. One success under the clip lifts
    # its types by at most log 2 per update, and BC leaves an unseen type 4-6 nats down (issue 19);
    # 0 is the paper's update.
    online_success_imitation: float = bounded(
        0.0, 0.0, 10.0, "", "a weight beside the online term's; at 10 the successes are all it learns"
    )

    def __post_init__(self) -> None:
        check_ranges(self)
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
        for name in ("bc_weight_decay", "alpha"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} = {value}: expected a finite number >= 0")
        if not 0.0 <= self.bc_label_smoothing < 1.0:
            raise ValueError(f"bc_label_smoothing = {self.bc_label_smoothing}: expected in [0, 1)")
        if not 0.0 <= self.bc_direction_smoothing < 0.5:
            raise ValueError(f"bc_direction_smoothing = {self.bc_direction_smoothing}: expected in [0, 0.5)")
        if self.bc_random_shift_px < 0:
            raise ValueError(f"bc_random_shift_px = {self.bc_random_shift_px}: expected >= 0")
        if self.offline_batch_size is not None and self.offline_batch_size < 0:
            raise ValueError(f"offline_batch_size = {self.offline_batch_size}: expected >= 0 or unset")
        for name in (
            "grad_clip_norm",
            "online_clip_high",
            "online_std_learning_rate",
        ):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} = {value}: expected a finite number > 0 or unset")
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
