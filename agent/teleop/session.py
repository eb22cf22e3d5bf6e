"""One demonstration at a time, by teleoperation in primitive space, on any robot backend.

The operator's commands (agent.teleop.controls) set the grasp offset g around the perceived handle
target, then each primitive C_i and its parameter c_i in turn (N = `[policy] num_primitives`). Each
step is previewed on the robot at `preview_speed` through the trial's own `PrimitiveExecutor` (grasp
G(g), `run_primitive`), the same drivers and the same `SafetyMonitor`, inside the trial's own guard
(`TrialSteps.guarded`); the operator accepts it or redoes it. A grasp is redone by releasing and going
back to the start; a primitive by releasing, going back, closing the object (the trial's scripted
close, then the operator) and replaying the accepted steps. Last the operator marks the object opened
or not. A safety trip ends the demonstration and keeps it out of the set. After every demonstration
the robot releases, returns to where I_s was seen and, when the object may be open, closes it as after
a trial. Only accepted demonstrations marked opened become episodes, written atomically; every
attempt's effort (commands, previews, redos, time on the robot's clock) is written beside them.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from agent.camera.interface import RGBDFrame
from agent.episodes import SUFFIX, Episode, save_episode
from agent.errors import ConfigError
from agent.loop.config import LoopConfig
from agent.loop.grasp import perceive_from_views
from agent.loop.protocols import GraspTargetSource, Resetter
from agent.loop.trial import TrialSteps, close_plan
from agent.primitives.config import PrimitiveConfig
from agent.primitives.executor import PrimitiveExecutor
from agent.rewards.button import EventReader, InputEvent
from agent.rewards.interface import RewardOutcome, RewardRequest, RewardSource
from agent.robot import Robot
from agent.safety import SafetyEvent
from agent.storage import atomic_write_bytes
from agent.teleop.config import TeleopConfig
from agent.teleop.controls import Command, TeleopDecoder
from agent.teleop.input import InputExhaustedError
from agent.trials.record import ClosePlan
from agent.types import GraspTarget, Pose2D, PrimitiveType

log = logging.getLogger(__name__)

SOURCE = "teleop"
ATTEMPTS = "attempts"  # the subfolder of effort records, one JSON file per demonstration attempt
TYPE_ORDER = (PrimitiveType.UNLOCK, PrimitiveType.ROTATE, PrimitiveType.OPEN)
FIRST_TYPE = PrimitiveType.OPEN  # what each step starts at: every category's last step is an Open
Outcome = Literal["saved", "not_opened", "tripped", "abandoned", "no_target", "not_ready"]
Say = Callable[[str], None]
# The live view: I_s, the perceived target, where G(g) puts the hook, and g (agent.teleop.view).
ShowView = Callable[[RGBDFrame, GraspTarget, tuple[float, float, float], tuple[float, float, float]], None]


@dataclass(frozen=True, kw_only=True)
class DemoAttempt:
    """What one demonstration attempt came to, and what it cost the operator, up to the decision (saved,
    kept out): putting the robot back afterwards is not counted.

    `commands` are the presses decoded as commands (ignored keys not counted), `redos` the previews
    taken back; `duration_s` runs on the robot's clock from the start of the demonstration: simulated
    seconds in the harness (the robot's motion, no operator thinking time), wall seconds on the robot."""

    index: int
    object_id: str
    outcome: Outcome
    episode: Path | None
    commands: int
    previews: int
    redos: int
    duration_s: float
    grasp_offset: tuple[float, float, float] | None = None
    types: tuple[str, ...] = ()
    params: tuple[float, ...] = ()
    safety: str | None = None
    sim_opened: bool | None = None  # the simulator's oracle at the mark, where there is one
    notes: tuple[str, ...] = ()


class _AbandonedError(Exception):
    """The operator ended the demonstration (or the recorded stream did)."""


class _TrippedError(Exception):
    def __init__(self, event: SafetyEvent) -> None:
        super().__init__(event.reason)
        self.event = event


def slowed(config: PrimitiveConfig, fraction: float) -> PrimitiveConfig:
    """The primitive layer at `fraction` of every speed, with every hold and timeout stretched by its
    inverse: a preview moves as far as the trial would (c scales a speed held for a time)."""
    if fraction == 1.0:
        return config
    f = fraction
    try:
        return dataclasses.replace(
            config,
            unlock_max_yaw_rate=config.unlock_max_yaw_rate * f,
            unlock_max_press_speed=config.unlock_max_press_speed * f,
            unlock_duration_s=config.unlock_duration_s / f,
            rotate_max_yaw_rate=config.rotate_max_yaw_rate * f,
            rotate_duration_s=config.rotate_duration_s / f,
            open_max_speed=config.open_max_speed * f,
            open_duration_s=config.open_duration_s / f,
            base_speed=config.base_speed * f,
            base_turn_rate=config.base_turn_rate * f,
            base_timeout_s=min(60.0, config.base_timeout_s / f),
            close_base_timeout_s=min(60.0, config.close_base_timeout_s / f),
            arm_speed=config.arm_speed * f,
            arm_turn_rate=config.arm_turn_rate * f,
            arm_timeout_s=min(60.0, config.arm_timeout_s / f),
        )
    except ValueError as err:
        raise ConfigError(f"[teleop] preview_speed = {fraction}: the slowed primitives: {err}") from err


class DemoRecorder:
    """Records demonstrations on an opened robot from the operator's opened `reader`.

    `grasp_targets` and `resetter` are the trial's own (`make_grasp_targets`, `resetter_for_robot`);
    `loop` the `[adapt]` table (views, resets, the close); `calibration` the key/value pairs of the
    calibration in force, stored in each episode. `say` shows the operator what is set and what to press;
    `show_view`, when given, is called with the live view's contents each time g changes.
    """

    def __init__(
        self,
        *,
        robot: Robot,
        reader: EventReader,
        grasp_targets: GraspTargetSource,
        resetter: Resetter,
        config: TeleopConfig,
        primitives: PrimitiveConfig,
        loop: LoopConfig,
        num_primitives: int,
        object_id: str,
        out: Path,
        operator: str,
        calibration: Sequence[tuple[str, str]] = (),
        say: Say | None = None,
        show_view: ShowView | None = None,
    ) -> None:
        if not operator:
            raise ConfigError("the operator's name is empty: say who gives the demonstrations")
        if num_primitives < 1:
            raise ConfigError(f"num_primitives = {num_primitives}: expected >= 1")
        self.robot = robot
        self.reader = reader
        self.config = config
        self.executor = PrimitiveExecutor(primitives)
        self.preview = PrimitiveExecutor(slowed(primitives, config.preview_speed))
        self.resetter = resetter
        self.loop = loop
        self.num_primitives = num_primitives
        self.object_id = object_id
        self.out = out
        self.operator = operator
        self.calibration = tuple(calibration)
        self.say: Say = say or (lambda text: log.info("%s", text))
        self.show_view = show_view
        self.decoder = TeleopDecoder()
        self.answers = OperatorAnswers(self)
        self.steps = TrialSteps(
            robot=robot,
            executor=self.executor,
            resetter=resetter,
            grasp_targets=grasp_targets,
            reward_source=self.answers,
            object_id=object_id,
            config=loop,
        )
        self.grasp_targets = grasp_targets
        self.exhausted = False
        self._pending: deque[InputEvent] = deque()

    # ---- the session

    def record(self, count: int | None = None) -> list[DemoAttempt]:
        """Demonstrations until `count` are saved (None: until the operator ends the session, or a
        recorded stream does). Every attempt, saved or not, is returned and written to `out/attempts`."""
        self.out.mkdir(parents=True, exist_ok=True)
        attempts: list[DemoAttempt] = []
        saved = 0
        with self.answers:
            start = self.resetter.current_pose()
            while count is None or saved < count:
                index = len(attempts)
                self.say(f"demo {index + 1} on {self.object_id}: press A (Space) to begin, Home (Esc) to end")
                try:
                    if self._wait({Command.PREVIEW, Command.ACCEPT, Command.ABANDON}) is Command.ABANDON:
                        break
                except _AbandonedError:
                    break
                attempt = self.record_one(index, start)
                attempts.append(attempt)
                saved += attempt.outcome == "saved"
                self.say(
                    f"demo {index + 1}: {attempt.outcome}"
                    + (f" -> {attempt.episode.name}" if attempt.episode else "")
                    + f" ({attempt.commands} commands, {attempt.previews} previews, {attempt.redos} redos)"
                )
                if self.exhausted:
                    break
        return attempts

    def record_one(self, index: int, start: Pose2D) -> DemoAttempt:
        """One demonstration from `start`: perceive, set and preview each step, mark, put back."""
        clock = self.robot.clock
        began = clock.now_s()
        commands0 = self.decoder.commands
        notes: list[str] = []
        events: list[SafetyEvent] = []
        draft = _Draft()

        def attempt(outcome: Outcome, **more: object) -> DemoAttempt:
            return DemoAttempt(
                index=index,
                object_id=self.object_id,
                outcome=outcome,
                commands=self.decoder.commands - commands0,
                previews=draft.previews,
                redos=draft.redos,
                duration_s=clock.now_s() - began,
                grasp_offset=draft.g if draft.grasped else None,
                types=tuple(t.name for t in draft.types),
                params=tuple(draft.params),
                notes=tuple(notes),
                **more,  # type: ignore[arg-type]
            )

        not_ready = self.steps.ready_at(start)
        if not_ready is not None:
            result = attempt("not_ready", episode=None, safety=None)
            self._write_attempt(result)
            return result
        # I_s with the hook where a trial's is (`look_position`), so BC sees the same images
        self.steps.guarded("look", lambda: self.executor.look(self.robot), [])
        view = perceive_from_views(
            self.robot,
            self.grasp_targets,
            self.resetter,
            self.steps.guarded,
            start=start,
            trial_index=index,
            seed=self.loop.seed,
            config=self.loop,
            notes=notes,
            look_aside=lambda: self.executor.look_aside(self.robot),
        )
        if view.target is None:
            self.say(f"no handle target: {view.refusal}")
            result = attempt("no_target", episode=None)
            self._write_attempt(result)
            self.steps.return_to(start, events, notes)
            return result
        frame, target, here = view.frame, view.target, view.pose
        opened = False
        try:
            self._demonstrate(draft, frame, target, here)
            sim_opened = self.robot.sim.object_success() if self.robot.sim is not None else None
            opened = self._mark(draft)
        except _TrippedError as trip:
            self.say(f"SAFETY TRIP: {trip.event.reason}; this demonstration is kept out")
            events.append(trip.event)
            result = attempt("tripped", episode=None, safety=trip.event.reason)
        except _AbandonedError:
            self.say("demonstration abandoned; it is kept out")
            result = attempt("abandoned", episode=None)
        else:
            path = self._save(frame, target, draft, sim_opened) if opened else None
            result = attempt("saved" if opened else "not_opened", episode=path, sim_opened=sim_opened)
        # The decision is made and recorded; what follows is putting the robot and the object back.
        self._write_attempt(result)
        self._put_back(index, here, draft, opened=opened, events=events, notes=notes)
        return result

    # ---- the phases of one demonstration

    def _demonstrate(self, draft: _Draft, frame: RGBDFrame, target: GraspTarget, here: Pose2D) -> None:
        self._grasp_phase(draft, frame, target, here)
        while len(draft.types) < self.num_primitives:
            self._step_phase(draft, target, here)

    def _grasp_phase(self, draft: _Draft, frame: RGBDFrame, target: GraspTarget, here: Pose2D) -> None:
        step = self.config.grasp_step
        moves = {
            Command.DEEPER: (0, step),
            Command.SHALLOWER: (0, -step),
            Command.LEFT: (1, step),  # g_y points to the robot's left along the door
            Command.RIGHT: (1, -step),
            Command.UP: (2, step),
            Command.DOWN: (2, -step),
        }
        while True:
            self._show_grasp(draft, frame, target)
            command = self._wait({*moves, Command.PREVIEW, Command.ABANDON})
            if command is Command.ABANDON:
                raise _AbandonedError
            if command in moves:
                axis, delta = moves[command]
                g = list(draft.g)
                g[axis] = _unit(g[axis] + delta)
                draft.g = (g[0], g[1], g[2])
                continue
            self.say(f"preview: grasp with g = {_vec(draft.g)} at {self.config.preview_speed:g} x speed")
            draft.previews += 1
            self._grasp(draft, target)
            if self._accept_or_redo():
                return
            draft.redos += 1
            self._back_to_start(here)

    def _step_phase(self, draft: _Draft, target: GraspTarget, here: Pose2D) -> None:
        i = len(draft.types)
        kind = FIRST_TYPE
        c = self.config.default_param(kind)
        while True:
            self.say(
                f"step {i + 1} of {self.num_primitives}: {kind.name} c = {c:+.2f}"
                " (left/right: type, up/down: c, A: preview)"
            )
            command = self._wait(
                {Command.LEFT, Command.RIGHT, Command.UP, Command.DOWN, Command.PREVIEW, Command.ABANDON}
            )
            if command is Command.ABANDON:
                raise _AbandonedError
            if command in (Command.LEFT, Command.RIGHT):
                turn = 1 if command is Command.RIGHT else -1
                kind = TYPE_ORDER[(TYPE_ORDER.index(kind) + turn) % len(TYPE_ORDER)]
                c = self.config.default_param(kind)
                continue
            if command in (Command.UP, Command.DOWN):
                delta = self.config.param_step if command is Command.UP else -self.config.param_step
                c = _unit(c + delta)
                continue
            self.say(
                f"preview: step {i + 1} {kind.name} c = {c:+.2f} at {self.config.preview_speed:g} x speed"
            )
            draft.previews += 1
            draft.moved_object = True
            self._primitive(kind, c, f"teleop_step_{i + 1}")
            if self._accept_or_redo():
                draft.types.append(kind)
                draft.params.append(c)
                return
            draft.redos += 1
            self._restart(draft, target, here)

    def _mark(self, draft: _Draft) -> bool:
        self.say("mark: Start (O) = opened, Back (N) = not opened")
        command = self._wait({Command.OPENED, Command.NOT_OPENED, Command.ABANDON})
        if command is Command.ABANDON:
            raise _AbandonedError
        return command is Command.OPENED

    def _accept_or_redo(self) -> bool:
        self.say("accept: X/Y (Enter), redo: B (Backspace)")
        command = self._wait({Command.ACCEPT, Command.REDO, Command.ABANDON})
        if command is Command.ABANDON:
            raise _AbandonedError
        return command is Command.ACCEPT

    # ---- motion, each through the trial's guard

    def _guarded(self, phase: str, step: Callable[[], object]) -> None:
        events: list[SafetyEvent] = []
        self.steps.guarded(phase, step, events)
        if events:
            raise _TrippedError(events[0])

    def _grasp(self, draft: _Draft, target: GraspTarget) -> None:
        robot = self.robot
        executed_from = self.resetter.current_pose()  # the close's frame, as a trial's execution takes it
        origin = robot.base.wheel_odometry().pose
        self._guarded("teleop_grasp", lambda: self.preview.grasp(robot, target, draft.g))
        moved = robot.base.wheel_odometry().pose.relative_to(origin)
        hook = moved.apply(self.executor.hook_in_base(robot))
        draft.plan = close_plan(executed_from, hook, draft.g, target)
        draft.grasped = True

    def _primitive(self, kind: PrimitiveType, c: float, phase: str) -> None:
        def run() -> None:
            self.robot.safety.require_clear()  # a trip latched while the operator was deciding
            self.preview.run_primitive(self.robot, kind, c)

        self._guarded(phase, run)

    def _back_to_start(self, here: Pose2D) -> None:
        events: list[SafetyEvent] = []
        self.steps.guarded("release", lambda: self.executor.release(self.robot), events)
        self.steps.return_to(here, events, [])
        if events:
            raise _TrippedError(events[0])

    def _restart(self, draft: _Draft, target: GraspTarget, here: Pose2D) -> None:
        """Take back a primitive: release, back to the start, the object closed, the grasp and the
        accepted steps again (at preview speed), so the step is set again from where it began."""
        self.say("redo: back to the start to replay the accepted steps")
        self._back_to_start(here)
        if self._ensure_closed(draft, notes=[]):
            self._back_to_start(here)  # the close leaves the base where it drove the handle to
        self._grasp(draft, target)
        for k, (kind, c) in enumerate(zip(draft.types, draft.params, strict=True)):
            self._primitive(kind, c, f"teleop_replay_{k + 1}")

    def _ensure_closed(self, draft: _Draft, notes: list[str], index: int = -1) -> bool:
        """Close the object as after a trial when it reads open; whether a close ran."""
        if self.steps.object_closed(index):
            return False
        final = self.robot.camera.async_read(self.loop.frame_timeout_s)
        self.steps.close(index, draft.plan, final, notes)
        return True

    def _put_back(
        self,
        index: int,
        here: Pose2D,
        draft: _Draft,
        *,
        opened: bool,
        events: list[SafetyEvent],
        notes: list[str],
    ) -> None:
        """After a demonstration: release, back to where I_s was seen, and the object closed when it may
        be open (it was marked opened, a step moved it, or a trip cut it short)."""
        self.steps.clear_latched_trip("during the demonstration")
        self.steps.guarded("release", lambda: self.executor.release(self.robot), events)
        self.steps.return_to(here, events, notes)
        if (opened or draft.moved_object or events) and self._ensure_closed(draft, notes, index):
            self.steps.guarded("release", lambda: self.executor.release(self.robot), events)
            self.steps.return_to(here, events, notes)  # the next demonstration starts where this one did

    # ---- input

    def _wait(self, wanted: set[Command]) -> Command:
        """The next command of `wanted`; others are told they do nothing now. A safety trip latched
        while waiting (the hook on a handle that moves) ends the demonstration."""
        while True:
            event = self.robot.safety.event
            if event is not None:
                raise _TrippedError(event)
            if not self._pending:
                try:
                    self._pending.extend(self.reader.read(0.25))
                except InputExhaustedError as err:
                    self.exhausted = True
                    self.say(f"input ended: {err}")
                    raise _AbandonedError from err
            while self._pending:  # one at a time: presses queued while the robot moved are kept
                command = self.decoder.feed(self._pending.popleft())
                if command is None:
                    continue
                if command in wanted:
                    return command
                self.say(f"{command.value}: does nothing now")

    def _show_grasp(self, draft: _Draft, frame: RGBDFrame, target: GraspTarget) -> None:
        point = self.executor.grasp_point(target, draft.g)
        if self.show_view is not None:
            self.show_view(frame, target, point, draft.g)
        self.say(
            f"grasp g = {_vec(draft.g)} -> grasp point {_vec(point, 3)} m in the base frame"
            f" (handle {_vec(target.p_base, 3)} m, {target.source});"
            " d-pad: along / up, LB/RB: depth, A: preview"
        )

    # ---- records

    def _save(self, frame: RGBDFrame, target: GraspTarget, draft: _Draft, sim_opened: bool | None) -> Path:
        stamp = time.time_ns()
        extra = {
            "grasp_target": target.source,
            "preview_speed": f"{self.config.preview_speed:g}",
            "redos": str(draft.redos),
            "previews": str(draft.previews),
        }
        if sim_opened is not None:
            extra["sim_opened"] = str(sim_opened).lower()
        episode = Episode(
            image_rgb=frame.rgb,
            image_depth_m=frame.depth_m,
            grasp_offset=draft.g,
            types=tuple(draft.types),
            params=tuple(draft.params),
            object_id=self.object_id,
            source=SOURCE,
            stamp_ns=stamp,
            success=True,
            operator=self.operator,
            calibration=self.calibration,
            extra=tuple(sorted(extra.items())),
        )
        n = len(list(self.out.glob(f"{self.object_id}-{SOURCE}-*{SUFFIX}")))
        while (path := self.out / f"{self.object_id}-{SOURCE}-{n:03d}{SUFFIX}").exists():
            n += 1
        return save_episode(path, episode)

    def _write_attempt(self, attempt: DemoAttempt) -> None:
        body = dataclasses.asdict(attempt)
        body["episode"] = attempt.episode.name if attempt.episode else None
        body["operator"] = self.operator
        body["clock"] = "simulated" if self.robot.sim is not None else "wall"
        name = f"{time.time_ns()}-{attempt.index:03d}.json"
        atomic_write_bytes(self.out / ATTEMPTS / name, json.dumps(body, indent=2).encode())


@dataclass
class _Draft:
    """The demonstration being set: what has been accepted so far, and its effort."""

    g: tuple[float, float, float] = (0.0, 0.0, 0.0)
    grasped: bool = False
    types: list[PrimitiveType] = dataclasses.field(default_factory=list)
    params: list[float] = dataclasses.field(default_factory=list)
    plan: ClosePlan | None = None
    moved_object: bool = False  # a primitive ran: the object may stand open
    previews: int = 0
    redos: int = 0


class OperatorAnswers(RewardSource):
    """The trial's questions after a demonstration ("is it closed?", "close it by hand") answered on
    the teleoperation device: accept = yes, redo = no. The close's own reward source, so the trial's
    close runs unchanged."""

    name = "teleop-operator"

    def __init__(self, recorder: DemoRecorder) -> None:
        self.recorder = recorder

    def _get_reward(self, request: RewardRequest) -> RewardOutcome:
        prompt = {
            "opened": "OPENED? accept = yes, redo = no",
            "closed": "CLOSED? accept (X / Enter) if the object is closed, redo (B / Backspace) if not",
            "close_by_hand": "CLOSE the object by hand, then press accept (X / Enter)",
        }[request.question]
        self.recorder.say(prompt)
        try:
            command = self.recorder._wait({Command.ACCEPT, Command.REDO})
        except (_AbandonedError, _TrippedError) as err:
            return RewardOutcome(value=None, source=self.name, reason=f"no answer: {err}")
        return RewardOutcome(
            value=1 if command is Command.ACCEPT else 0, source=self.name, reason=command.value
        )


def _unit(v: float) -> float:
    return round(max(-1.0, min(1.0, v)), 6)  # steps of 0.05 stay exact decimals in the record


def _vec(v: Sequence[float], digits: int = 2) -> str:
    return "(" + ", ".join(f"{x:+.{digits}f}" for x in v) + ")"


__all__ = ["DemoAttempt", "DemoRecorder", "OperatorAnswers", "slowed"]
