"""The QEMU route: Debian's own kernel in a TCG guest, the host's root over 9p, vcan0 from an initramfs.

Facts in shared/specs/vcan-in-qemu.md: KVM hangs on these machines, so TCG with `-cpu max` (torch's
wheel needs instructions that qemu64 lacks); pytest's capture needs TMPDIR on a guest tmpfs, because
9p loses files that are unlinked while open. User code is about 5x slower than native, but syscalls
are not trapped one by one as under UML, so the guest does not stall for seconds.
"""

from __future__ import annotations

import fcntl
import json
import lzma
import os
import platform
import shlex
import shutil
import subprocess
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from tests.vcan.routes.common import (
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

# What the guest loads, in the order modprobe's dependency list gives (virtio first, vcan last).
MODULES = ("virtio_pci", "9pnet_virtio", "9p", "can", "can-raw", "can-bcm", "can-dev", "vcan")
TOOLS = {
    "qemu-system-x86_64": "qemu-system-x86",
    "cpio": "cpio",
    "depmod": "kmod",
    "modprobe": "kmod",
    "dpkg-deb": "dpkg",
}
STATIC_BUSYBOX = Path("/bin/busybox")  # from busybox-static: the initramfs has no libc
BUSYBOX_APPLETS = ("sh", "mount", "insmod", "ip", "mkdir", "chroot", "cat", "echo", "sleep", "sync", "uname")

INIT = r"""#!/bin/sh
# PID 1 of the owmm vcan guest (tests/vcan/routes/qemu.py): load CAN, mount the host's root, run the job.
# owmm_job, owmm_tmp and owmm_status come from the kernel command line (unknown words become init's env).
export PATH=/bin
off() { sync; echo o > /proc/sysrq-trigger; sleep 60; }
fail() { echo "[vcan-runner] inside QEMU: $1 failed"; echo 1 > "/mnt$owmm_status"; off; }
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs dev /dev
for m in $(cat /modules/order); do insmod "/modules/$m" || fail "insmod $m"; done
mount -t 9p -o "trans=virtio,version=9p2000.L,msize=512000$owmm_9p" hostroot /mnt || fail "mounting the host's root"
ip link set lo up || fail "ip link set lo up"
ip link add dev vcan0 type vcan || fail "ip link add vcan0"
ip link set up vcan0 || fail "ip link set up vcan0"
for d in proc sys dev; do mount --bind "/$d" "/mnt/$d" || fail "bind /$d"; done
mkdir -p /dev/shm && mount -t tmpfs shm /mnt/dev/shm || fail "mounting /dev/shm"
mount -t tmpfs tmp "/mnt$owmm_tmp" || fail "mounting the guest's TMPDIR"
echo "[vcan-runner] inside QEMU: kernel $(uname -r), vcan0 up"
chroot /mnt /bin/sh "$owmm_job"
off
"""


@dataclass(frozen=True, kw_only=True)
class QemuKernel:
    """Debian's kernel and an initramfs that loads its CAN modules, cached on the host."""

    release: str  # e.g. 6.1.0-59-amd64
    vmlinuz: Path
    initrd: Path


def _kernel_package() -> str:
    """The kernel package that Debian's `linux-image-amd64` points at on this machine's release."""

    def depends() -> str:
        out = run_tool(["apt-cache", "depends", "linux-image-amd64"], what="apt-cache depends").stdout
        for line in out.splitlines():
            word = line.split(":", 1)[-1].strip()
            if line.strip().startswith("Depends:") and word.startswith("linux-image-"):
                return word
        return ""

    package = depends()
    if not package:
        run_tool(["apt-get", "update"], what="apt-get update")  # a fresh machine may have no lists
        package = depends()
    if not package:
        raise RouteUnavailableError("apt knows no linux-image-amd64 to take the guest kernel from")
    return package


def _load_cached(entry: Path) -> QemuKernel | None:
    try:
        manifest = json.loads((entry / MANIFEST).read_text())
        kernel = QemuKernel(
            release=manifest["release"], vmlinuz=entry / "vmlinuz", initrd=entry / "initrd.gz"
        )
    except (OSError, ValueError, KeyError):
        return None
    return kernel if kernel.vmlinuz.is_file() and kernel.initrd.is_file() else None


def _is_static(binary: Path) -> bool:
    head = binary.read_bytes()[:65536]
    return head.startswith(b"\x7fELF") and b"ld-linux" not in head


def _module_order(root: Path, release: str) -> list[Path]:
    """Every module file MODULES need, dependencies first, each once (modprobe --show-depends)."""
    run_tool([find_tool("depmod") or "depmod", "-b", str(root), release], what="depmod")
    order: dict[Path, None] = {}
    for module in MODULES:
        shown = run_tool(
            [find_tool("modprobe") or "modprobe", "-d", str(root), "-S", release, "--show-depends", module],
            what=f"modprobe --show-depends {module}",
        ).stdout
        for line in shown.splitlines():
            words = line.split()
            if len(words) >= 2 and words[0] == "insmod":
                order.setdefault(Path(words[1]), None)
    if not order:
        raise RouteUnavailableError(f"kernel {release} has none of the modules {MODULES}")
    return list(order)


def _build_initrd(root: Path, release: str, into: Path) -> None:
    tree = into.parent / "initramfs"
    shutil.rmtree(tree, ignore_errors=True)
    for folder in ("bin", "modules", "proc", "sys", "dev", "mnt"):
        (tree / folder).mkdir(parents=True)
    shutil.copy2(STATIC_BUSYBOX, tree / "bin/busybox")
    for applet in BUSYBOX_APPLETS:
        (tree / "bin" / applet).symlink_to("busybox")
    names = []
    for module in _module_order(root, release):
        name = module.name
        if name.endswith(".xz"):  # busybox's insmod takes plain .ko files
            name = name.removesuffix(".xz")
            (tree / "modules" / name).write_bytes(lzma.decompress(module.read_bytes()))
        else:
            shutil.copy2(module, tree / "modules" / name)
        names.append(name)
    (tree / "modules/order").write_text("\n".join(names) + "\n")
    (tree / "init").write_text(INIT)
    (tree / "init").chmod(0o755)
    listing = "\n".join(str(p.relative_to(tree)) for p in sorted(tree.rglob("*"))) + "\n"
    with into.open("wb") as out:
        cpio = subprocess.Popen(
            ["cpio", "-o", "-H", "newc", "--quiet"], cwd=tree, stdin=subprocess.PIPE, stdout=subprocess.PIPE
        )
        gzip = subprocess.Popen(["gzip", "-9"], stdin=cpio.stdout, stdout=out)
        assert cpio.stdin is not None
        assert cpio.stdout is not None
        cpio.stdout.close()
        cpio.stdin.write((".\n" + listing).encode())
        cpio.stdin.close()
        if cpio.wait() != 0 or gzip.wait() != 0:
            raise RouteUnavailableError("packing the initramfs with cpio | gzip failed")
    shutil.rmtree(tree)


def _fetch(entry: Path, package: str) -> QemuKernel:
    shutil.rmtree(entry, ignore_errors=True)
    entry.mkdir(parents=True)
    with tempfile.TemporaryDirectory(prefix="deb-", dir=entry.parent) as scratch:
        log(f"fetching {package} from this machine's apt sources (about 70 MB)")
        run_tool(
            ["apt-get", "-oAPT::Sandbox::User=root", "download", package],
            what="apt-get download",
            cwd=Path(scratch),
        )
        debs = sorted(Path(scratch).glob("*.deb"))
        if len(debs) != 1:
            raise RouteUnavailableError(f"apt-get download {package} gave {len(debs)} files")
        root = Path(scratch, "root")
        run_tool(["dpkg-deb", "-x", str(debs[0]), str(root)], what=f"dpkg -x {debs[0].name}")
        kernels = sorted((root / "boot").glob("vmlinuz-*"))
        if len(kernels) != 1:
            raise RouteUnavailableError(f"{package} holds {len(kernels)} kernels")
        release = kernels[0].name.removeprefix("vmlinuz-")
        shutil.copy2(kernels[0], entry / "vmlinuz")
        _build_initrd(root, release, entry / "initrd.gz")
    (entry / MANIFEST).write_text(json.dumps({"package": package, "release": release}) + "\n")
    kernel = _load_cached(entry)
    if kernel is None:
        raise RouteUnavailableError(f"cache entry {entry} is incomplete after building it")
    return kernel


def prepare() -> QemuKernel:
    """The cached guest kernel and initramfs, fetched and built on first use (needs root for apt)."""
    if platform.machine() != "x86_64":
        raise RouteUnavailableError(f"the QEMU route is set up for x86_64 only, not {platform.machine()}")
    ensure_packages({**TOOLS, "busybox": "busybox-static"})
    if not _is_static(STATIC_BUSYBOX):
        raise RouteUnavailableError(f"{STATIC_BUSYBOX} is dynamically linked: install busybox-static")
    root = cache_root() / "qemu"
    root.mkdir(parents=True, exist_ok=True)
    with (root / "lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # a second runner waits and then reuses this one's build
        cached = sorted(p for p in root.iterdir() if p.is_dir() and (p / MANIFEST).is_file())
        for entry in reversed(cached):
            kernel = _load_cached(entry)
            if kernel is not None:
                log(f"using cached guest kernel {kernel.release} from {entry}")
                return kernel
        started = time.monotonic()
        package = _kernel_package()
        kernel = _fetch(root / package.removeprefix("linux-image-"), package)
        log(f"guest kernel {kernel.release} and initramfs cached in {time.monotonic() - started:.1f} s")
        return kernel


def run(kernel: QemuKernel, commands: Sequence[Sequence[str]]) -> int:
    """Boot the guest, run `commands` inside it (from the repository root) and return the job's status."""
    timeout_s = env_float("OWMM_VCAN_TIMEOUT_S", 3600.0)
    mem = os.environ.get("OWMM_VCAN_MEM", "4G")
    cpus = str(max(1, min(os.cpu_count() or 1, 4)))
    log(f"route: QEMU TCG guest, Debian kernel {kernel.release}, host root over 9p, mem={mem}, {cpus} vCPUs")
    with tempfile.TemporaryDirectory(prefix="owmm-vcan-") as work:
        status, job, guest_tmp = Path(work, "status"), Path(work, "job.sh"), Path(work, "tmp")
        guest_tmp.mkdir()
        job.write_text(job_script(commands, status, tmpdir=guest_tmp))
        options = os.environ.get("OWMM_VCAN_9P", ",cache=loose")
        append = f"console=ttyS0 quiet panic=-1 owmm_job={job} owmm_tmp={guest_tmp} owmm_status={status}"
        append += f" owmm_9p={options}" if options else ""
        command = [
            *("qemu-system-x86_64", "-accel", "tcg", "-cpu", "max", "-m", mem, "-smp", cpus),
            *("-nographic", "-no-reboot", "-net", "none", "-monitor", "none"),
            *("-kernel", str(kernel.vmlinuz), "-initrd", str(kernel.initrd), "-append", append),
            *("-fsdev", "local,id=hostroot,path=/,security_model=none,multidevs=remap"),
            *("-device", "virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot"),
        ]
        if " " in work or any(" " in str(p) for p in (kernel.vmlinuz, kernel.initrd)):
            raise RouteUnavailableError(f"a path with a space cannot go on the kernel command line: {work}")
        log("guest command: " + shlex.join(command[:8]) + " ...")
        return boot(command, status_file=status, timeout_s=timeout_s, what="QEMU")
