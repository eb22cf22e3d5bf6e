"""Runs the `vcan` test tier on a real kernel vcan0: the host's if it has CAN, else one in a guest kernel.

Usage, from the repository root: `.venv/bin/python tests/vcan/run.py [pytest args]`, or
`tests/vcan/run.py --exec COMMAND [ARGS]` to run any command beside vcan0 (benchmarks). Exits with
pytest's status; "no tests collected" and "the tier could not run" are failures.

Routes where the host kernel has no CAN, in order (`OWMM_VCAN_ROUTE` = auto, qemu or uml): a QEMU guest
with Debian's kernel (shared/specs/vcan-in-qemu.md), then User-Mode Linux (vcan-in-uml.md). The log
says which one ran. Environment: OWMM_VCAN_HOG_PASSES (after the plain pass, this many more with a CPU
hog on every guest CPU, default 0), OWMM_VCAN_TIMEOUT_S (the whole guest run, default 3600),
OWMM_VCAN_TEST_TIMEOUT_S (per test in the guest, default 900), OWMM_VCAN_MEM (guest memory),
OWMM_VCAN_GUEST_NICE (the guest's niceness on the host, default -10: root raises it over other work),
OWMM_DEBIAN_MIRROR (UML: else taken from the system's apt sources), OWMM_ALLOW_NO_VCAN=1 (outside CI
only: exit 0, loudly, when no route works).
"""

from __future__ import annotations

import os
import platform
import re
import shlex
import socket
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run as a script: the repository's packages

from tests.vcan.routes import qemu, uml
from tests.vcan.routes.common import (
    CHANNEL,
    REPO_ROOT,
    RouteUnavailableError,
    env_float,
    job_script,
    log,
)

PYTEST_NO_TESTS = 5
ROUTES = ("qemu", "uml")
# Busy loops on every guest CPU at normal priority: the tier must hold on a loaded machine.
HOG_START = 'hog=""; for i in $(seq "$(nproc)"); do sh -c "while :; do :; done" & hog="$hog $!"; done'
HOG_STOP = "kill $hog; wait $hog 2>/dev/null; true"


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


# --- route 0: the host kernel's own vcan0 --------------------------------------------------------------


def host_can_problem() -> str | None:
    """None when the host kernel has AF_CAN and a vcan0 that is up, else why not."""
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW):
            pass
    except (OSError, AttributeError) as err:
        return f"AF_CAN socket failed ({err})"
    if not Path("/sys/class/net", CHANNEL).exists():
        made = subprocess.run(
            ["ip", "link", "add", "dev", CHANNEL, "type", "vcan"], capture_output=True, text=True, check=False
        )
        if made.returncode != 0:
            return f"`ip link add dev {CHANNEL} type vcan` failed: {made.stderr.strip()}"
    up = subprocess.run(["ip", "link", "set", "up", CHANNEL], capture_output=True, text=True, check=False)
    if up.returncode != 0:
        return f"`ip link set up {CHANNEL}` failed: {up.stderr.strip()}"
    return None


# --- what runs beside vcan0 ----------------------------------------------------------------------------


class CollectionError(Exception):
    """pytest could not collect the vcan tests on the host; carries pytest's exit status."""

    def __init__(self, status: int) -> None:
        super().__init__(f"pytest collection exited {status}")
        self.status = status


def names_a_path(arg: str) -> bool:
    if arg.startswith("-"):
        return False
    return (REPO_ROOT / arg.split("::", 1)[0]).exists()


def vcan_test_files(pytest_args: Sequence[str]) -> list[str]:
    """The files holding the selected vcan tests, collected on the host where imports are fast.

    Handing only these to the guest keeps it from importing the whole suite (torch included) at the
    guest's slower speed. Where the caller named paths itself, they are left to decide (returns []).
    """
    command = [sys.executable, "-m", "pytest", "-m", "vcan", "--collect-only", "-q", *pytest_args]
    done = subprocess.run(command, cwd=REPO_ROOT, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        sys.stdout.write(done.stdout + done.stderr)
        raise CollectionError(done.returncode)
    if any(names_a_path(arg) for arg in pytest_args):
        return []
    files = dict.fromkeys(
        m.group(1) for m in re.finditer(r"^(\S+?\.py)(?:::|: \d)", done.stdout, re.MULTILINE)
    )
    return list(files)


def pytest_lines(pytest_args: Sequence[str], test_files: Sequence[str], hog_passes: int) -> list[str]:
    """The guest's job: the tier once, then `hog_passes` more times with every CPU kept busy."""
    per_test_s = env_float("OWMM_VCAN_TEST_TIMEOUT_S", 900.0)
    pytest = [sys.executable, "-m", "pytest", "-m", "vcan", "-v", f"--timeout={per_test_s:.0f}"]
    # No vcan test uses these plugins, and their imports cost tens of seconds in a guest.
    pytest += ["-p", "no:hypothesispytest", "-p", "no:anyio"]
    run = shlex.join([*pytest, *pytest_args, *test_files])
    lines = ['echo "[vcan-runner] pass 1: the vcan tier"', run]
    if hog_passes:
        lines.append(HOG_START)
        for n in range(hog_passes):
            lines += [
                f'echo "[vcan-runner] pass {n + 2}: the vcan tier with a CPU hog on $(nproc) CPUs"',
                run,
            ]
        lines.append(HOG_STOP)
    return lines


def hog_passes() -> int:
    raw = os.environ.get("OWMM_VCAN_HOG_PASSES", "0") or "0"
    if not raw.isdigit():
        raise RouteUnavailableError(f"OWMM_VCAN_HOG_PASSES={raw!r}: expected a count of passes")
    return int(raw)


def run_on_host(lines: Sequence[str]) -> int:
    """The guests' job script, run here: the same passes and hog, the same status rule."""
    with tempfile.TemporaryDirectory(prefix="owmm-vcan-") as work:
        status_file, job = Path(work, "status"), Path(work, "job.sh")
        job.write_text(job_script(lines, status_file))
        subprocess.run(["sh", str(job)], cwd=REPO_ROOT, check=False)
        try:
            return int(status_file.read_text().strip())
        except (OSError, ValueError):
            log("FAILED: the job script left no exit status")
            return 1


def run_in_guest(lines: Sequence[str]) -> int:
    """Run the shell `lines` in the first route that can be prepared; RouteUnavailableError if none."""
    wanted = os.environ.get("OWMM_VCAN_ROUTE", "auto") or "auto"
    if wanted not in ("auto", *ROUTES):
        raise RouteUnavailableError(f"OWMM_VCAN_ROUTE={wanted!r}: expected auto, qemu or uml")
    problems = []
    for name in ROUTES if wanted == "auto" else (wanted,):
        try:
            if name == "qemu":
                return qemu.run(qemu.prepare(), lines)
            return uml.run(uml.prepare(), lines)
        except RouteUnavailableError as err:
            problems.append(f"{name}: {err}")
            log(f"route {name} cannot be used: {err}")
    raise RouteUnavailableError("; ".join(problems))


def main(argv: Sequence[str]) -> int:
    args = list(argv)
    executing = args[:1] == ["--exec"]
    host_problem = host_can_problem()
    if host_problem is None:
        log(f"route: host kernel {platform.release()} with its own {CHANNEL}")
        lines = [shlex.join(args[1:])] if executing else pytest_lines(args, [], hog_passes())
        status = run_on_host(lines)
    else:
        log(f"host kernel {platform.release()} has no usable CAN: {host_problem}")
        try:
            if executing:
                lines = [shlex.join(args[1:])]
            else:
                lines = pytest_lines(args, vcan_test_files(args), hog_passes())
            status = run_in_guest(lines)
        except CollectionError as err:
            log(f"FAILED: collecting the vcan tests on the host: {err}")
            return err.status
        except RouteUnavailableError as err:
            reason = f"no kernel CAN ({host_problem}) and no guest route: {err}"
            if os.environ.get("OWMM_ALLOW_NO_VCAN") == "1" and not in_ci():
                log(f"WARNING: vcan tier NOT RUN (OWMM_ALLOW_NO_VCAN=1): {reason}")
                return 0
            log(f"FAILED: vcan tier cannot run: {reason}")
            return 1
    if status == PYTEST_NO_TESTS and not executing:
        log("FAILED: pytest collected no vcan tests")
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
