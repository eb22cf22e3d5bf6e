"""The User-Mode Linux route: Debian sid's UML kernel with the host's root as hostfs (the fallback).

Facts in shared/specs/vcan-in-uml.md. User code runs at native speed but every syscall goes through
ptrace; the vcan tier saw stalls of seconds there, which is why the QEMU route is tried first.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import platform
import re
import shlex
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from tests.vcan.routes.common import (
    CHANNEL,
    MANIFEST,
    RouteUnavailableError,
    boot,
    cache_root,
    ensure_packages,
    env_float,
    find_tool,
    job_script,
    log,
    run_tool,
)

# The build the spec verified; any other 7.x UML build sid carries is taken only when this one is gone.
UML_VERSION = "7.2um1"
UML_SERIES = re.compile(r"7\.\d+um\d+")
CAN_MODULES = (
    "net/can/can.ko",
    "net/can/can-raw.ko",
    "net/can/can-bcm.ko",
    "drivers/net/can/dev/can-dev.ko",
    "drivers/net/can/vcan.ko",
)
LIBC_DIR = "usr/lib/x86_64-linux-gnu"


@dataclass(frozen=True, kw_only=True)
class UmlKernel:
    """An unpacked, patched UML kernel in the cache, with the CAN modules it loads."""

    version: str  # Debian package version, e.g. 7.2um1
    release: str  # kernel release, e.g. 7.2.7
    binary: Path
    modules_dir: Path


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
    root = cache_root() / "uml"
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
    root = cache_root() / "uml"
    root.mkdir(parents=True, exist_ok=True)
    with (root / "lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a second runner waits and then reuses this one's fetch
        kernel = cached_kernel()
        if kernel:
            return kernel
        if platform.machine() != "x86_64":
            raise RouteUnavailableError(f"the UML route is set up for x86_64 only, not {platform.machine()}")
        ensure_packages({"patchelf": "patchelf", "insmod": "kmod"})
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


def prepare() -> UmlKernel:
    """The cached UML kernel, fetched from Debian sid on first use (needs root for apt)."""
    kernel = cached_kernel()
    if kernel:
        log(f"using cached User-Mode Linux {kernel.version} from {kernel.binary.parents[3]}")
        return kernel
    started = time.monotonic()
    kernel = fetch_kernel()
    log(f"User-Mode Linux {kernel.version} cached in {time.monotonic() - started:.1f} s")
    return kernel


def init_script(kernel: UmlKernel, job: Path, status_file: Path) -> str:
    """PID 1 of the UML guest: load CAN, bring up vcan0, run the job on the host's root, power off."""
    status = shlex.quote(str(status_file))
    fail = f'fail() {{ echo "[vcan-runner] inside UML: $1"; echo 1 > {status}; poweroff -f; }}'
    lines = [
        "#!/bin/sh",
        "# Generated by tests/vcan/run.py: PID 1 of a User-Mode Linux booted on the host's filesystem.",
        "export PATH=/usr/local/bin:/usr/bin:/bin:/usr/local/sbin:/usr/sbin:/sbin",
        fail,
        "mount -t proc proc /proc || fail 'mount proc'",
        "mount -t sysfs sysfs /sys || fail 'mount sysfs'",
        *(f"insmod {shlex.quote(str(kernel.modules_dir / m))} || fail 'insmod {m}'" for m in CAN_MODULES),
        f"ip link add dev {CHANNEL} type vcan || fail 'ip link add {CHANNEL}'",
        f"ip link set up {CHANNEL} || fail 'ip link set up {CHANNEL}'",
        f'echo "[vcan-runner] inside UML: kernel $(uname -r), {CHANNEL} up"',
        f"/bin/sh {shlex.quote(str(job))}",
        "sync",
        "poweroff -f",
    ]
    return "\n".join(lines) + "\n"


def run(kernel: UmlKernel, commands: Sequence[Sequence[str]]) -> int:
    """Boot UML, run `commands` inside it (from the repository root) and return the job's status."""
    timeout_s = env_float("OWMM_VCAN_TIMEOUT_S", 3600.0)
    mem = os.environ.get("OWMM_VCAN_MEM", "1G")
    log(f"route: User-Mode Linux {kernel.version} (kernel {kernel.release}), hostfs root, mem={mem}")
    with tempfile.TemporaryDirectory(prefix="owmm-vcan-") as work:
        # The host's /tmp is the guest's /tmp (hostfs root), so these paths mean the same inside.
        status, job, init = Path(work, "status"), Path(work, "job.sh"), Path(work, "init.sh")
        job.write_text(job_script(commands, status))
        init.write_text(init_script(kernel, job, status))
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
        return boot(command, status_file=status, timeout_s=timeout_s, what="UML")
