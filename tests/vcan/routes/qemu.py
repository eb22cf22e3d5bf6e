"""The QEMU route: Debian's own kernel in a TCG guest, the host's root over 9p, vcan0 from an initramfs.

Facts in shared/specs/vcan-in-qemu.md: KVM hangs on these machines, so TCG with `-cpu max` (torch's
wheel needs instructions that qemu64 lacks); pytest's capture needs TMPDIR on a guest tmpfs, because
9p loses files that are unlinked while open. User code is about 5x slower than native, but syscalls
are not trapped one by one as under UML, so the guest does not stall for seconds.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import lzma
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from tests.vcan.routes.common import (
    MANIFEST,
    REPO_ROOT,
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
MODULES = (
    *("virtio_pci", "9pnet_virtio", "9p", "virtio_blk", "ext4", "overlay"),
    *("can", "can-raw", "can-bcm", "can-dev", "vcan"),
)
TOOLS = {
    "qemu-system-x86_64": "qemu-system-x86",
    "cpio": "cpio",
    "depmod": "kmod",
    "modprobe": "kmod",
    "dpkg-deb": "dpkg",
    "mkfs.ext4": "e2fsprogs",
}
STATIC_BUSYBOX = Path("/bin/busybox")  # from busybox-static: the initramfs has no libc
BUSYBOX_APPLETS = (
    *("sh", "mount", "insmod", "ip", "mkdir", "chroot", "cat", "echo", "sleep", "sync", "uname"),
    *("tr", "cut"),
)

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
mount -t 9p -o "trans=virtio,version=9p2000.L,msize=512000$owmm_9p" hostroot /mnt || fail "mounting 9p"
ip link set lo up || fail "ip link set lo up"
ip link add dev vcan0 type vcan || fail "ip link add vcan0"
ip link set up vcan0 || fail "ip link set up vcan0"
# The repository comes as a snapshot on a read-only ext4 disk (vda) under a tmpfs overlay, and the
# Python trees on more disks (vdb, ...) over their own paths: a read or a page fault through 9p costs a
# round trip each (a bag read 5x slower than from tmpfs), and a fault taken with the GIL held stalls
# every thread of that process. What the job writes in the repository stays in the guest.
if [ -n "$owmm_repo" ]; then
  mkdir -p /repo /rw && mount -t ext4 -o ro,noload /dev/vda /repo || fail "mounting the repository's disk"
  mount -t tmpfs rw /rw && mkdir /rw/upper /rw/work || fail "the overlay's tmpfs"
  mount -t overlay repo -o lowerdir=/repo,upperdir=/rw/upper,workdir=/rw/work "/mnt$owmm_repo" \
    || fail "the repository's overlay"
fi
i=1
for dst in $(echo "$owmm_images" | tr , " "); do
  disk=/dev/vd$(echo abcdefgh | cut -c$((i + 1)))
  mkdir -p "/img$i" && mount -t ext4 -o ro,noload "$disk" "/img$i" || fail "mounting $disk"
  mount --bind "/img$i" "/mnt$dst" || fail "binding $disk over $dst"
  i=$((i + 1))
done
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


def _initramfs_version() -> str:
    """Changes with what the initramfs holds, so a cached one built from other code is rebuilt."""
    return hashlib.sha256(repr((INIT, MODULES, BUSYBOX_APPLETS)).encode()).hexdigest()[:16]


def _load_cached(entry: Path) -> QemuKernel | None:
    try:
        manifest = json.loads((entry / MANIFEST).read_text())
        if manifest.get("initramfs") != _initramfs_version():
            return None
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
    manifest = {"package": package, "release": release, "initramfs": _initramfs_version()}
    (entry / MANIFEST).write_text(json.dumps(manifest) + "\n")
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


KEPT_TREE_IMAGES = 6  # about 3.6 GB: three checkouts' venvs and their base installation


def python_trees() -> list[Path]:
    """This interpreter's venv and base installation, where they are folders of their own (not /usr)."""
    trees: list[Path] = []
    for prefix in (sys.prefix, sys.base_prefix):
        tree = Path(prefix).resolve()
        if tree not in trees and tree.is_dir() and len(tree.parts) > 2 and tree.parts[1] != "usr":
            trees.append(tree)
    return trees


def _tree_fingerprint(tree: Path) -> str:
    """Changes when packages come, go or change version (pip rewrites the folders it installs into)."""
    digest = hashlib.sha256(str(tree).encode())
    for folder in sorted({tree, *tree.glob("lib/python3*/site-packages")}):
        digest.update(f"{folder}:{folder.stat().st_mtime_ns}:".encode())
        digest.update("|".join(sorted(p.name for p in folder.iterdir())).encode())
    return digest.hexdigest()[:16]


def tree_images(trees: Sequence[Path]) -> list[Path]:
    """A read-only ext4 image of each tree (`mkfs.ext4 -d`), cached by its fingerprint."""
    root = cache_root() / "qemu" / "images"
    root.mkdir(parents=True, exist_ok=True)
    images = []
    with (root / "lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        for tree in trees:
            stem = "-".join(tree.parts[1:])[:80]
            image = root / f"{stem}-{_tree_fingerprint(tree)}.ext4"
            if not image.is_file():
                for stale in root.glob(f"{stem}-*.ext4"):
                    stale.unlink()
                started = time.monotonic()
                partial = image.with_suffix(".partial")
                size = _mkfs_ext4(tree, partial)
                partial.rename(image)
                log(f"image of {tree} built in {time.monotonic() - started:.1f} s ({size / 2**20:.0f} MiB)")
            os.utime(image)  # its last use, for the pruning below
            images.append(image)
        # Each checkout's venv gets an image of its own (CI clones into a new folder each run): keep
        # the most recently used few, so the cache does not grow by gigabytes a run.
        by_use = sorted(root.glob("*.ext4"), key=lambda p: p.stat().st_mtime, reverse=True)
        for old in by_use[KEPT_TREE_IMAGES:]:
            if old not in images:
                old.unlink()
    return images


# Caches and outputs a test never reads; the venv is a disk of its own.
NOT_IN_REPO_IMAGE = (".venv", ".git", ".mypy_cache", ".ruff_cache", ".pytest_cache", "runs")


def repo_image(into: Path) -> Path:
    """A snapshot of the repository as an ext4 image (a fresh one each run: the code changes)."""
    staging = into / "repo"
    shutil.copytree(REPO_ROOT, staging, symlinks=True, ignore=lambda folder, _names: _excluded(Path(folder)))
    for mountpoint in NOT_IN_REPO_IMAGE[:1]:
        (staging / mountpoint).mkdir(exist_ok=True)  # where the venv's disk is bound
    image = into / "repo.ext4"
    _mkfs_ext4(staging, image)
    shutil.rmtree(staging)
    return image


def _mkfs_ext4(tree: Path, image: Path) -> int:
    """An ext4 image holding `tree` (mkfs.ext4 -d: no mount, no root needed), 30 % + 64 MiB larger
    than its files; returns their size in bytes."""
    size = sum(p.lstat().st_size for p in tree.rglob("*"))
    run_tool(
        [
            find_tool("mkfs.ext4") or "mkfs.ext4",
            *("-q", "-F", "-d", str(tree), "-E", "root_owner=0:0", "-O", "^has_journal"),
            str(image),
            f"{size * 13 // 10 // 1024 + 65536}k",
        ],
        what=f"mkfs.ext4 -d {tree}",
    )
    return size


def _excluded(folder: Path) -> list[str]:
    return list(NOT_IN_REPO_IMAGE) if folder == REPO_ROOT else []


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
        disks: list[Path] = []
        trees: list[Path] = []
        if os.environ.get("OWMM_VCAN_IMAGES", "1") != "0":
            trees = python_trees()
            disks = [repo_image(Path(work)), *tree_images(trees)]
            append += f" owmm_repo={REPO_ROOT} owmm_images={','.join(map(str, trees))}"
        command = [
            *("qemu-system-x86_64", "-accel", "tcg", "-cpu", "max", "-m", mem, "-smp", cpus),
            *("-nographic", "-no-reboot", "-net", "none", "-monitor", "none"),
            *("-kernel", str(kernel.vmlinuz), "-initrd", str(kernel.initrd), "-append", append),
            *("-fsdev", "local,id=hostroot,path=/,security_model=none,multidevs=remap"),
            *("-device", "virtio-9p-pci,fsdev=hostroot,mount_tag=hostroot"),
        ]
        for disk in disks:
            command += ["-drive", f"file={disk},if=virtio,format=raw,readonly=on"]
        named = [job, guest_tmp, status, REPO_ROOT, *trees]
        if any(" " in str(p) or "," in str(p) for p in named):
            raise RouteUnavailableError(
                f"a path with a space or comma cannot go on the kernel command line: {named}"
            )
        log("guest command: " + shlex.join(command[:8]) + " ...")
        return boot(command, status_file=status, timeout_s=timeout_s, what="QEMU")
