"""The `owmm` command (also `python -m agent`): a thin shell of subcommands over importable code.

Subcommands are found lazily, so `owmm --help` imports no driver: the table below maps a name to a
`module:register` function, and the harness adds its own through the `owmm.commands` entry points.
`register(subparsers)` adds one parser whose `func(args) -> int` runs the command. A command of the
table (`owmm adapt`, what the robot runs) loads no entry point: the harness and the calibration tools
stay out of the robot's process.

Exit status (`agent.service.exits`): 0 done; 2 a permanent error (a usage error, `ConfigError`,
`DataError`, a run folder locked, unwritable or on a full disk), which running again will not mend;
3 a device, a safety trip, a robot that could not be made ready, which a restart may get past;
130 / 143 stopped by SIGINT / SIGTERM (motion zeroed, devices closed). An expected error is one line
on stderr, never a traceback. systemd/owmm-agent.service restarts on 3, not 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, NoReturn

from agent.service.exits import EXIT_PERMANENT, EXIT_RETRY, exit_status
from agent.service.stop import StopRequested, stop_on_signals

log = logging.getLogger("owmm")

COMMANDS_GROUP = "owmm.commands"
EXIT_BAD_INPUT = EXIT_PERMANENT  # argparse's own status for a usage error
EXIT_FAILED = EXIT_RETRY

# name -> "module:register". One line per command family; keep them sorted.
COMMANDS: dict[str, str] = {
    "arm": "agent.cli.arm_cmd:register",
    "base": "agent.cli.base_cmd:register",
    "config": "agent.cli.config_cmd:register",
    "demos": "agent.cli.demos_cmd:register",
    "learn": "agent.cli.learn_cmd:register",
    "replay": "agent.cli.replay_cmd:register",
    "trials": "agent.cli.trials_cmd:register",
}

# Commands of the table that an entry point extends, with the subcommands that are the agent's own:
# `owmm demos record` is the robot's (no entry point loaded), `owmm demos --sim` the harness's.
EXTENDED: dict[str, frozenset[str]] = {"demos": frozenset({"record"})}

Register = Callable[[Any], None]


def _own_registrars() -> list[Register]:
    found: list[Register] = []
    for target in COMMANDS.values():
        module_name, func = target.split(":")
        found.append(getattr(importlib.import_module(module_name), func))
    return found


def _plugin_registrars() -> list[Register]:
    found: list[Register] = []
    for ep in entry_points(group=COMMANDS_GROUP):
        try:
            found.append(ep.load())
        except ImportError as err:  # an optional extra is not installed: its commands are not listed
            log.debug("command group %s unavailable: %s", ep.name, err)
    return found


def _global_options(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument(
        "--config", type=Path, default=None, help="agent config file (TOML); default: the simulated robot"
    )
    parser.add_argument("--log-level", default=None, choices=["DEBUG", "INFO", "WARNING", "ERROR"])
    return parser


class _UnreadableError(Exception):
    pass


class _CommandWordParser(argparse.ArgumentParser):
    """The global options and the command word, nothing else; a mistake is left to the real parser."""

    def __init__(self) -> None:
        super().__init__(add_help=False)
        self.add_argument("--config")
        self.add_argument("--log-level")
        self.add_argument("command", nargs="?")
        self.add_argument("subcommand", nargs="?")

    def error(self, message: str) -> NoReturn:
        raise _UnreadableError(message)


def _command_words(argv: Sequence[str]) -> tuple[str | None, str | None]:
    """The command `argv` names and the word after it; None for none (`owmm --help`) or for an `argv`
    it cannot read."""
    try:
        known, _ = _CommandWordParser().parse_known_args(argv)
    except _UnreadableError:
        return None, None
    return known.command, known.subcommand


def _needs_plugins(argv: Sequence[str], own: dict[str, Any]) -> bool:
    command, subcommand = _command_words(argv)
    if command not in own:
        return True
    return command in EXTENDED and subcommand not in EXTENDED[command]


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The `owmm` parser with every command, or, for an `argv` naming a command of `COMMANDS`, without
    the entry points' commands (which that `argv` cannot reach)."""
    parser = _global_options(
        argparse.ArgumentParser(prog="owmm", description="Open-world mobile manipulation agent.")
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for register in _own_registrars():
        register(sub)
    if argv is None or _needs_plugins(argv, sub.choices):
        for register in _plugin_registrars():
            register(sub)
    return parser


def configure_logging(level: str) -> None:
    """Configure logging once, journald-friendly: plain lines, no colour, timestamps only on a TTY
    (journald stamps every line itself). An already configured root logger (a host program, pytest)
    keeps its handlers and only gets the level."""
    root = logging.getLogger()
    if not root.handlers:
        tty = sys.stderr.isatty()
        fmt = (
            "%(asctime)s %(levelname)s %(name)s: %(message)s"
            if tty
            else "%(levelname)s %(name)s: %(message)s"
        )
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter(fmt))
        root.addHandler(handler)
    root.setLevel(level)


def main(argv: Sequence[str] | None = None) -> int:
    try:
        argv = sys.argv[1:] if argv is None else argv
        parser = build_parser(argv)
        args = parser.parse_args(argv)
        configure_logging(args.log_level or "INFO")
        if args.config is not None:
            # Every command refuses a wrong file, even one that reads none of it (issue 20: a range).
            from agent.config import load_config  # noqa: PLC0415 (`owmm --help` stays light)

            load_config(args.config)
        with stop_on_signals():
            status: int = args.func(args)
    except StopRequested as stop:
        log.warning("stopped by %s: motion zeroed and devices closed", stop)
        return stop.exit_status
    except KeyboardInterrupt:  # outside the main thread, where no handler is installed
        log.warning("interrupted")
        return 130
    except BrokenPipeError:
        # The reader went away (`owmm trials list ... | head`): stop quietly. Pointing stdout at
        # /dev/null keeps the interpreter's own flush at exit from raising again (Python docs, SIGPIPE).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except Exception as err:
        expected = exit_status(err)
        if expected is None:
            raise  # a bug: the traceback is what is needed
        log.error("%s", err)
        return expected
    return status
