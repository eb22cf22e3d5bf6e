"""Runs the `vcan` test tier on a real kernel vcan0: the host's if it has CAN, else one in User-Mode Linux.

Usage, from the repository root: `.venv/bin/python tests/vcan/run.py [pytest args]`. Exits with pytest's
status; "no tests collected" and "the tier could not run" are failures (spec: shared/specs/vcan-in-uml.md).
Environment: OWMM_VCAN_TIMEOUT_S (whole UML run, default 1200), OWMM_VCAN_TEST_TIMEOUT_S (per test inside UML,
default 900), OWMM_VCAN_MEM (UML memory, default 1G), OWMM_DEBIAN_MIRROR (else taken from the system's apt
sources), OWMM_ALLOW_NO_VCAN=1 (outside CI only: exit 0, loudly, when neither route works).
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import platform
import re
import select
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
CHANNEL = "vcan0"

# The build the spec verified; any other 7.x UML build sid carries is taken only when this one is gone.
UML_VERSION = "7.2um1"
UML_SERIES = re.compile(r"7\.\d+um\d+")
CAN_MODULES = (
    "net/can/can.ko",
    "net/can/can-raw.ko",
    "drivers/net/can/dev/can-dev.ko",
    "drivers/net/can/vcan.ko",
)
LIBC_DIR = "usr/lib/x86_64-linux-gnu"
MANIFEST = "manifest.json"  # written last: a cache entry without it is incomplete and is rebuilt
PYTEST_NO_TESTS = 5
FETCH_TIMEOUT_S = 900.0


class RouteUnavailableError(Exception):
    """A route to a CAN kernel cannot be used here; the message says why."""


@dataclass(frozen=True, kw_only=True)
class UmlKernel:
    """An unpacked, patched UML kernel in the cache, with the CAN modules it loads."""

    version: str  # Debian package version, e.g. 7.2um1
    release: str  # kernel release, e.g. 7.2.7
    binary: Path
    modules_dir: Path


def log(message: str) -> None:
    print(f"[vcan-runner] {message}", flush=True)


def env_float(name: str, default: float) -> float:
    raw = os.environ.get(name, "")
    if not raw:
        return default
    try:
        value = float(raw)
    except ValueError:
        raise RouteUnavailableError(f"{name}={raw!r} is not a number of seconds") from None
    if value <= 0:
        raise RouteUnavailableError(f"{name}={raw!r} must be positive")
    return value


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


# --- route 1: the host kernel's own vcan0 --------------------------------------------------------------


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


def run_on_host(pytest_args: Sequence[str]) -> int:
    log(f"route: host kernel {platform.release()} with its own {CHANNEL}")
    command = [sys.executable, "-m", "pytest", "-m", "vcan", "-v", *pytest_args]
    return subprocess.run(command, cwd=REPO_ROOT, check=False).returncode


# --- route 2: fetch and cache Debian sid's UML kernel ---------------------------------------------------


def cache_root() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "owmm" / "uml"


def run_tool(
    command: Sequence[str], *, what: str, timeout_s: float = FETCH_TIMEOUT_S, cwd: Path | None = None
) -> subprocess.CompletedProcess[str]:
    """Run a set-up command; its failure becomes RouteUnavailableError carrying the command's own words."""
    try:
        done = subprocess.run(
            list(command),
            cwd=cwd,
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "DEBIAN_FRONTEND": "noninteractive", "LC_ALL": "C"},
        )
    except FileNotFoundError as err:
        raise RouteUnavailableError(f"{what}: {command[0]} not found") from err
    except subprocess.TimeoutExpired as err:
        raise RouteUnavailableError(f"{what}: timed out after {timeout_s:.0f} s") from err
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        raise RouteUnavailableError(f"{what} failed (exit {done.returncode}): {' | '.join(tail)}")
    return done


def ensure_host_tools() -> None:
    """patchelf (to point UML at sid's libc) and insmod (kmod) come from the host's own Debian."""
    missing = [pkg for tool, pkg in (("patchelf", "patchelf"), ("insmod", "kmod")) if not find_tool(tool)]
    if not missing:
        return
    if os.geteuid() != 0:
        raise RouteUnavailableError(f"need {' '.join(missing)} installed and am not root to apt-get them")
    log(f"installing {' '.join(missing)} with apt-get")
    install = ["apt-get", "install", "-y", "--no-install-recommends", *missing]
    try:
        run_tool(install, what="apt-get install")
    except RouteUnavailableError:
        run_tool(["apt-get", "update"], what="apt-get update")  # a fresh machine may have no package lists
        run_tool(install, what="apt-get install")


def find_tool(name: str) -> str | None:
    # insmod lives in /sbin or /usr/sbin, which a non-login PATH may lack.
    return shutil.which(name) or shutil.which(name, path="/usr/local/sbin:/usr/sbin:/sbin")


def parse_sources() -> Iterator[tuple[str, list[str], str | None]]:
    """(uri, suites, signed_by) of every `deb` entry of the system's apt sources, both file formats."""
    etc = Path("/etc/apt")
    one_line = [etc / "sources.list", *sorted((etc / "sources.list.d").glob("*.list"))]
    for path in one_line:
        if not path.is_file():
            continue
        for raw in path.read_text(errors="replace").splitlines():
            line = raw.split("#", 1)[0].strip()
            signed_by = None
            options = re.match(r"deb\s+\[([^]]*)\]\s*", line)
            if options:
                found = re.search(r"signed-by=(\S+)", options.group(1))
                signed_by = found.group(1) if found else None
                line = "deb " + line[options.end() :]
            fields = line.split()
            if len(fields) >= 3 and fields[0] == "deb":
                yield fields[1], [fields[2]], signed_by
    for path in sorted((etc / "sources.list.d").glob("*.sources")):
        for stanza in re.split(r"\n\s*\n", path.read_text(errors="replace")):
            keys: dict[str, str] = {}
            for raw in stanza.splitlines():
                if raw.startswith("#") or ":" not in raw or raw[:1].isspace():
                    continue
                key, _, value = raw.partition(":")
                keys[key.strip().lower()] = value.strip()
            if "deb" in keys.get("types", "").split() and keys.get("enabled", "yes") != "no":
                for uri in keys.get("uris", "").split():
                    yield uri, keys.get("suites", "").split(), keys.get("signed-by")


def debian_mirror() -> tuple[str, str | None]:
    """The Debian archive this machine is set up to use (so no mirror is hard-coded), and its keyring."""
    override = os.environ.get("OWMM_DEBIAN_MIRROR")
    if override:
        return override, None
    codename = ""
    with contextlib.suppress(OSError):
        found = re.search(r"^VERSION_CODENAME=(\S+)", Path("/etc/os-release").read_text(), re.MULTILINE)
        codename = found.group(1).strip("\"'") if found else ""
    for uri, suites, signed_by in parse_sources():
        if codename in suites or "sid" in suites or "unstable" in suites:
            # An inline key block is no file: then the system's trusted keys verify sid.
            return uri, signed_by if signed_by and Path(signed_by).is_file() else None
    raise RouteUnavailableError(
        f"no Debian archive for {codename or 'this release'} in /etc/apt sources (set OWMM_DEBIAN_MIRROR)"
    )


class PrivateApt:
    """apt-get against sid with its own sources, lists and caches: the system's apt state is never touched."""

    def __init__(self, state_dir: Path) -> None:
        mirror, signed_by = debian_mirror()
        option = f"[signed-by={signed_by}] " if signed_by else ""
        (state_dir / "lists" / "partial").mkdir(parents=True)
        (state_dir / "cache" / "archives" / "partial").mkdir(parents=True)
        sources = state_dir / "sources.list"
        sources.write_text(f"deb {option}{mirror} sid main\n")
        self.mirror = mirror
        self.lists = state_dir / "lists"
        self.options = [
            f"-oDir::Etc::SourceList={sources}",
            "-oDir::Etc::SourceParts=/dev/null",
            "-oDir::Etc::Preferences=/dev/null",
            "-oDir::Etc::PreferencesParts=/dev/null",
            f"-oDir::State::Lists={state_dir / 'lists'}",
            f"-oDir::State::extended_states={state_dir / 'extended_states'}",
            f"-oDir::Cache={state_dir / 'cache'}",
            "-oAPT::Sandbox::User=root",  # downloads land in our root-owned folder
        ]

    def update(self) -> None:
        what = f"apt-get update of sid from {self.mirror}"
        done = run_tool(["apt-get", *self.options, "update"], what=what)
        # apt-get update exits 0 when a mirror cannot be reached; an empty lists folder tells.
        if not any(self.lists.glob("*Packages*")):
            problems = [ln for ln in (done.stdout + done.stderr).splitlines() if ln.startswith(("E:", "W:"))]
            raise RouteUnavailableError(f"{what} fetched no package list: {' | '.join(problems[-3:])}")

    def versions(self, package: str) -> list[str]:
        out = run_tool(
            ["apt-cache", *self.options, "madison", package], what=f"apt-cache madison {package}"
        ).stdout
        return [line.split("|")[1].strip() for line in out.splitlines() if line.count("|") >= 2]

    def download(self, specs: Sequence[str], into: Path) -> list[Path]:
        before = set(into.glob("*.deb"))
        command = ["apt-get", *self.options, "download", *specs]
        run_tool(command, what=f"apt-get download {' '.join(specs)}", cwd=into)
        return sorted(set(into.glob("*.deb")) - before)


def version_key(version: str) -> tuple[int, ...]:
    return tuple(int(part) for part in re.findall(r"\d+", version))


def load_cached(entry: Path) -> UmlKernel | None:
    try:
        manifest = json.loads((entry / MANIFEST).read_text())
        kernel = UmlKernel(
            version=manifest["version"],
            release=manifest["release"],
            binary=entry / "root/usr/bin/linux.uml",
            modules_dir=entry / "root/usr/lib/uml/modules" / manifest["release"] / "kernel",
        )
    except (OSError, ValueError, KeyError):
        return None
    if kernel.binary.is_file() and all((kernel.modules_dir / m).is_file() for m in CAN_MODULES):
        return kernel
    return None


def cached_kernel() -> UmlKernel | None:
    """The pinned version if cached, else the newest other cached 7.x build (a fallback fetch is reused)."""
    root = cache_root()
    pinned = load_cached(root / UML_VERSION)
    if pinned:
        return pinned
    others = [p for p in root.glob("*") if p.is_dir() and UML_SERIES.fullmatch(p.name)]
    for entry in sorted(others, key=lambda p: version_key(p.name), reverse=True):
        kernel = load_cached(entry)
        if kernel:
            return kernel
    return None


def fetch_kernel() -> UmlKernel:
    """Download sid's user-mode-linux and libc6, unpack them, keep only what boots CAN, patch the binary."""
    root = cache_root()
    root.mkdir(parents=True, exist_ok=True)
    with (root / "lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a second runner waits and then reuses this one's fetch
        kernel = cached_kernel()
        if kernel:
            return kernel
        if platform.machine() != "x86_64":
            raise RouteUnavailableError(f"the UML route is set up for x86_64 only, not {platform.machine()}")
        ensure_host_tools()
        with tempfile.TemporaryDirectory(prefix="apt-", dir=root) as scratch:
            apt = PrivateApt(Path(scratch))
            log(f"fetching Debian sid's user-mode-linux and libc6 from {apt.mirror} (about 40 MB)")
            apt.update()
            offered = [v for v in apt.versions("user-mode-linux") if UML_SERIES.fullmatch(v)]
            if not offered:
                raise RouteUnavailableError("Debian sid has no 7.x user-mode-linux any more")
            version = UML_VERSION if UML_VERSION in offered else max(offered, key=version_key)
            if version != UML_VERSION:
                log(f"sid no longer has user-mode-linux {UML_VERSION}; taking {version}")
            debs = apt.download([f"user-mode-linux={version}", "libc6"], Path(scratch))
            return install_entry(root / version, version, debs)


def install_entry(entry: Path, version: str, debs: Sequence[Path]) -> UmlKernel:
    shutil.rmtree(entry, ignore_errors=True)
    unpacked = entry / "root"
    unpacked.mkdir(parents=True)
    for deb in debs:
        run_tool(["dpkg-deb", "-x", str(deb), str(unpacked)], what=f"dpkg -x {deb.name}")
    modules_root = unpacked / "usr/lib/uml/modules"
    releases = sorted(p.name for p in modules_root.glob("*") if p.is_dir())
    binary = unpacked / "usr/bin/linux.uml"
    if len(releases) != 1 or not binary.is_file():
        raise RouteUnavailableError(
            f"user-mode-linux {version} has an unexpected layout (modules: {releases})"
        )
    release = releases[0]
    # Only the CAN modules are needed; the other ~170 MB of modules are dropped from the cache.
    keep = modules_root / release / "kernel"
    wanted = {keep / m for m in CAN_MODULES}
    missing = [str(m) for m in wanted if not m.is_file()]
    if missing:
        raise RouteUnavailableError(f"user-mode-linux {version} lacks CAN modules: {missing}")
    for path in sorted(modules_root.rglob("*"), reverse=True):
        if path.is_file() and path not in wanted:
            path.unlink()
        elif path.is_dir() and not any(path.iterdir()):
            path.rmdir()
    shutil.rmtree(unpacked / "usr/share", ignore_errors=True)
    libc = unpacked / LIBC_DIR
    # UML needs glibc 2.38+; running it through ld.so directly fails, so the binary itself is repointed.
    run_tool(
        [
            find_tool("patchelf") or "patchelf",
            "--set-interpreter",
            str(libc / "ld-linux-x86-64.so.2"),
            "--set-rpath",
            str(libc),
            str(binary),
        ],
        what="patchelf linux.uml",
    )
    reported = run_tool([str(binary), "--version"], what="linux.uml --version", timeout_s=60).stdout.strip()
    if reported != release:
        raise RouteUnavailableError(
            f"linux.uml {version} reports kernel {reported!r} but its modules are {release!r}"
        )
    (entry / MANIFEST).write_text(json.dumps({"version": version, "release": release}) + "\n")
    kernel = load_cached(entry)
    if kernel is None:
        raise RouteUnavailableError(f"cache entry {entry} is incomplete after unpacking")
    return kernel


def uml_kernel() -> UmlKernel:
    kernel = cached_kernel()
    if kernel:
        log(f"using cached User-Mode Linux {kernel.version} from {kernel.binary.parents[3]}")
        return kernel
    started = time.monotonic()
    kernel = fetch_kernel()
    log(f"User-Mode Linux {kernel.version} cached in {time.monotonic() - started:.1f} s")
    return kernel


# --- boot UML with the host's filesystem as root and run pytest inside ---------------------------------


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

    Handing only these to the guest keeps it from importing the whole suite (torch included) through
    UML's slow syscalls. Where the caller named paths itself, they are left to decide (returns []).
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


# Variables that describe this process's shell, not the test environment.
NOT_FORWARDED = {"PWD", "OLDPWD", "SHLVL", "_", "TERM", "COLUMNS", "LINES"}


def init_script(
    kernel: UmlKernel, pytest_args: Sequence[str], test_files: Sequence[str], status_file: Path
) -> str:
    forwarded = {
        k: v for k, v in os.environ.items() if k not in NOT_FORWARDED and re.fullmatch(r"[A-Za-z_]\w*", k)
    }
    forwarded.update(PYTHONUNBUFFERED="1", PYTHONDONTWRITEBYTECODE="1", TERM="dumb")
    forwarded.setdefault("HOME", str(Path.home()))
    forwarded.setdefault("PATH", "/usr/local/bin:/usr/bin:/bin")
    forwarded["PATH"] += ":/usr/local/sbin:/usr/sbin:/sbin"
    per_test_s = env_float("OWMM_VCAN_TEST_TIMEOUT_S", 900.0)
    pytest = [sys.executable, "-m", "pytest", "-m", "vcan", "-v", f"--timeout={per_test_s:.0f}"]
    pytest += [*pytest_args, *test_files]
    lines = [
        "#!/bin/sh",
        "# Generated by tests/vcan/run.py: PID 1 of a User-Mode Linux booted on the host's filesystem.",
        *(f"export {k}={shlex.quote(v)}" for k, v in sorted(forwarded.items())),
        'fail() { echo "[vcan-runner] inside UML: $1"; echo 1 > ' + shlex.quote(str(status_file)) + "; "
        "poweroff -f; }",
        "mount -t proc proc /proc || fail 'mount proc'",
        "mount -t sysfs sysfs /sys || fail 'mount sysfs'",
        *(f"insmod {shlex.quote(str(kernel.modules_dir / m))} || fail 'insmod {m}'" for m in CAN_MODULES),
        f"ip link add dev {CHANNEL} type vcan || fail 'ip link add {CHANNEL}'",
        f"ip link set up {CHANNEL} || fail 'ip link set up {CHANNEL}'",
        f'echo "[vcan-runner] inside UML: kernel $(uname -r), {CHANNEL} up"',
        f"cd {shlex.quote(str(REPO_ROOT))} || fail 'cd repo'",
        shlex.join(pytest),
        f"echo $? > {shlex.quote(str(status_file))}",
        "sync",
        "poweroff -f",
    ]
    return "\n".join(lines) + "\n"


def stream_until_exit(process: subprocess.Popen[bytes], deadline: float) -> bool:
    """Copy UML's console to our stdout as it comes; False when the deadline passed first."""
    assert process.stdout is not None
    fd = process.stdout.fileno()
    pending = b""
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        ready, _, _ = select.select([fd], [], [], min(remaining, 1.0))
        if not ready:
            continue
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        pending = (pending + chunk).replace(b"\r\n", b"\n")  # the guest's tty turns LF into CRLF
        *lines, pending = pending.split(b"\n")
        for line in lines:
            sys.stdout.buffer.write(line + b"\n")
        sys.stdout.flush()
    if pending:
        sys.stdout.buffer.write(pending + b"\n")
        sys.stdout.flush()
    try:
        process.wait(timeout=max(deadline - time.monotonic(), 1.0))
    except subprocess.TimeoutExpired:
        return False
    return True


def kill_group(process: subprocess.Popen[bytes]) -> None:
    # UML runs its guest processes as host children of its own; the whole session goes.
    with contextlib.suppress(ProcessLookupError):
        os.killpg(process.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        process.wait(timeout=30)


def raise_exit(signum: int, _frame: object) -> None:
    raise SystemExit(128 + signum)


def run_in_uml(kernel: UmlKernel, pytest_args: Sequence[str], test_files: Sequence[str]) -> int:
    timeout_s = env_float("OWMM_VCAN_TIMEOUT_S", 1200.0)
    mem = os.environ.get("OWMM_VCAN_MEM", "1G")
    log(f"route: User-Mode Linux {kernel.version} (kernel {kernel.release}), hostfs root, mem={mem}")
    with tempfile.TemporaryDirectory(prefix="owmm-vcan-") as work:
        # The host's /tmp is the guest's /tmp (hostfs root), so these paths mean the same inside.
        status_file = Path(work, "status")
        init = Path(work, "init.sh")
        init.write_text(init_script(kernel, pytest_args, test_files, status_file))
        init.chmod(0o755)
        command = [
            str(kernel.binary),
            f"mem={mem}",
            "root=/dev/root",
            "rootfstype=hostfs",
            "rootflags=/",
            "rw",
            "quiet",
            f"init={init}",
            "con=null",
            "con0=fd:0,fd:1",
        ]
        # UML runs in its own session (so it can be killed whole); take it down with us on SIGTERM too.
        for stop in (signal.SIGTERM, signal.SIGHUP):
            signal.signal(stop, raise_exit)
        started = time.monotonic()
        process = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        try:
            finished = stream_until_exit(process, started + timeout_s)
        finally:
            if process.poll() is None:
                kill_group(process)
        elapsed = time.monotonic() - started
        if not finished:
            log(f"FAILED: UML run exceeded OWMM_VCAN_TIMEOUT_S={timeout_s:.0f} s and was killed")
            return 1
        try:
            status = int(status_file.read_text().strip())
        except (OSError, ValueError):
            log(f"FAILED: UML exited {process.returncode} after {elapsed:.1f} s without a pytest exit status")
            return 1
        log(f"UML run took {elapsed:.1f} s; pytest exit status {status}")
        return status


def main(argv: Sequence[str]) -> int:
    pytest_args = list(argv)
    host_problem = host_can_problem()
    if host_problem is None:
        status = run_on_host(pytest_args)
    else:
        log(f"host kernel {platform.release()} has no usable CAN: {host_problem}")
        try:
            test_files = vcan_test_files(pytest_args)
        except CollectionError as err:
            log(f"FAILED: collecting the vcan tests on the host: {err}")
            return err.status
        try:
            status = run_in_uml(uml_kernel(), pytest_args, test_files)
        except RouteUnavailableError as err:
            reason = f"no kernel CAN ({host_problem}) and UML could not be used: {err}"
            if os.environ.get("OWMM_ALLOW_NO_VCAN") == "1" and not in_ci():
                log(f"WARNING: vcan tier NOT RUN (OWMM_ALLOW_NO_VCAN=1): {reason}")
                return 0
            log(f"FAILED: vcan tier cannot run: {reason}")
            return 1
    if status == PYTEST_NO_TESTS:
        log("FAILED: pytest collected no vcan tests")
    return status


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
