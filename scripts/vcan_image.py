"""The vcan VM's boot image: the host's kernel, its CAN modules and a static busybox in a
small initramfs whose init mounts the host's root over 9p and runs the guest script.

Part of ``scripts/vcan_vm.py`` (its harness: the guest script, QEMU, the console and the
budget); standard library only, like it.
"""

from __future__ import annotations

import hashlib
import lzma
import os
import re
import shutil
import stat
import subprocess
from dataclasses import dataclass
from pathlib import Path

#: Prefix of the lines init and the guest script print for the harness.
MARK = "DRILLBENCH-VM:"


class UsageError(Exception):
    """Bad usage or a missing prerequisite: reported in one line, exit status 2."""


@dataclass
class Kernel:
    version: str
    image: Path
    modules_dir: Path


# --------------------------------------------------------------------------- host checks


def find_qemu() -> str:
    qemu = shutil.which("qemu-system-x86_64")
    if qemu is None:
        raise UsageError("qemu-system-x86_64 not found: install the Debian package qemu-system-x86")
    return qemu


def find_busybox() -> Path:
    for cand in ("/bin/busybox", "/usr/bin/busybox"):
        p = Path(cand)
        if p.is_file() and not _has_interpreter(p.read_bytes()):
            return p
    raise UsageError("static busybox not found: install the Debian package busybox-static")


def _has_interpreter(elf: bytes) -> bool:
    """Whether a 64-bit ELF is dynamically linked (has PT_INTERP): the initramfs has no libc."""
    if elf[:5] != b"\x7fELF\x02":
        return True  # not an x86-64 ELF: unusable either way
    phoff, phentsize, phnum = (
        int.from_bytes(elf[0x20:0x28], "little"),
        int.from_bytes(elf[0x36:0x38], "little"),
        int.from_bytes(elf[0x38:0x3A], "little"),
    )
    pt_interp = 3
    return any(
        int.from_bytes(elf[phoff + i * phentsize : phoff + i * phentsize + 4], "little")
        == pt_interp
        for i in range(phnum)
    )


def find_kernel(explicit: str | None) -> Kernel:
    """The newest /boot/vmlinuz-* that has a matching /lib/modules/<version>/modules.dep."""
    if explicit:
        candidates = [Path(explicit)]
    else:
        candidates = sorted(Path("/boot").glob("vmlinuz-*"), key=_version_key, reverse=True)
    for image in candidates:
        version = image.name.removeprefix("vmlinuz-")
        moddir = Path("/lib/modules") / version
        if image.is_file() and (moddir / "modules.dep").is_file():
            if not os.access(image, os.R_OK):
                raise UsageError(f"{image} is not readable: run as root (Debian makes it 0600)")
            return Kernel(version, image, moddir)
    if explicit:
        raise UsageError(f"{explicit}: no such kernel, or no /lib/modules/<version> for it")
    raise UsageError(
        "no kernel in /boot with its modules: install the Debian package linux-image-amd64"
    )


def _version_key(p: Path) -> list[int]:
    return [int(n) for n in re.findall(r"\d+", p.name)]


def resolve_modules(moddir: Path, wanted: list[str]) -> list[Path]:
    """Module files for ``wanted`` and their dependencies, each after its dependencies."""
    deps: dict[str, tuple[str, list[str]]] = {}
    for line in (moddir / "modules.dep").read_text().splitlines():
        path, _, rest = line.partition(":")
        deps[_modname(path)] = (path, [_modname(d) for d in rest.split()])
    builtin = set()
    if (moddir / "modules.builtin").is_file():
        builtin = {_modname(x) for x in (moddir / "modules.builtin").read_text().split()}
    order: list[Path] = []
    seen: set[str] = set()

    def visit(name: str) -> None:
        if name in seen:
            return
        seen.add(name)
        if name not in deps:
            if name in builtin:
                return  # compiled into this kernel: nothing to load
            raise UsageError(f"kernel module {name} not found in {moddir}")
        path, needs = deps[name]
        for dep in needs:
            visit(dep)
        order.append(moddir / path)

    for name in wanted:
        visit(name.replace("-", "_"))
    return order


def _modname(path: str) -> str:
    name = Path(path).name
    name = re.sub(r"\.ko(\.(xz|zst|gz))?$", "", name)
    return name.replace("-", "_")


def read_module(path: Path) -> bytes:
    """The module's ELF bytes: busybox insmod cannot decompress, so the host does."""
    data = path.read_bytes()
    if path.suffix == ".xz":
        return lzma.decompress(data)
    if path.suffix == ".gz":
        import gzip

        return gzip.decompress(data)
    if path.suffix == ".zst":
        zstd = shutil.which("zstd")
        if zstd is None:
            raise UsageError(f"{path} is zstd-compressed: install the Debian package zstd")
        return subprocess.run([zstd, "-dc", str(path)], capture_output=True, check=True).stdout
    return data


# --------------------------------------------------------------------------- initramfs


class Cpio:
    """A minimal writer of the "newc" cpio format the kernel unpacks as initramfs."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.ino = 1

    def _entry(
        self, name: str, mode: int, data: bytes = b"", rdev: tuple[int, int] = (0, 0)
    ) -> None:
        fields = [self.ino, mode, 0, 0, 1, 0, len(data), 0, 0, rdev[0], rdev[1], len(name) + 1, 0]
        self.ino += 1
        self.buf += b"070701" + b"".join(b"%08X" % f for f in fields) + name.encode() + b"\0"
        self._pad()
        self.buf += data
        self._pad()

    def _pad(self) -> None:
        self.buf += b"\0" * (-len(self.buf) % 4)

    def dir(self, name: str) -> None:
        self._entry(name, stat.S_IFDIR | 0o755)

    def file(self, name: str, data: bytes, mode: int = 0o644) -> None:
        self._entry(name, stat.S_IFREG | mode, data)

    def symlink(self, name: str, target: str) -> None:
        self._entry(name, stat.S_IFLNK | 0o777, target.encode())

    def chardev(self, name: str, major: int, minor: int) -> None:
        self._entry(name, stat.S_IFCHR | 0o600, rdev=(major, minor))

    def finish(self) -> bytes:
        self._entry("TRAILER!!!", 0)
        return bytes(self.buf)


# The VM's /init (busybox sh).  It never returns: on any failure it says so and powers off;
# the host then finds no exit status and fails with the console log.
INIT = r"""#!/bin/busybox sh
/bin/busybox mkdir -p /proc /sys /dev /host /rw /newroot /results
/bin/busybox --install -s /bin
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
up() { cut -d' ' -f1 /proc/uptime; }
die() { echo "MARK FAILED: $*"; sync; poweroff -f; sleep 10; }
echo "MARK init started at uptime $(up) s"
for m in $(cat /modules.order); do
  insmod "/lib/modules/$m" || die "insmod $m"
done
mount -t 9p -o trans=virtio,version=9p2000.L,ro,cache=loose,msize=512000 hostroot /host \
  || die "mount host root over 9p"
mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000 results /results \
  || die "mount results share over 9p"
# Writes land in a tmpfs upper layer: the host's files are never touched.
mount -t tmpfs -o size=75% rw /rw
mkdir -p /rw/upper /rw/work
mount -t overlay -o lowerdir=/host,upperdir=/rw/upper,workdir=/rw/work root /newroot \
  || die "mount overlay root"
# /tmp and /run stay the overlay's (writable, in RAM): a tmpfs there would hide a
# checkout or venv that lives under them on the host.
for d in /proc /sys /dev /run; do mkdir -p /newroot$d; done
mount -t proc proc /newroot/proc
mount -t sysfs sys /newroot/sys
mount -t devtmpfs dev /newroot/dev
mkdir -p /newroot/dev/pts /newroot/dev/shm
mount -t devpts devpts /newroot/dev/pts
mount -t tmpfs shm /newroot/dev/shm
mkdir -p /newroot/run/vcan-vm
mount --move /results /newroot/run/vcan-vm
echo "MARK root ready at uptime $(up) s"
chroot /newroot /bin/sh /run/vcan-vm/guest.sh
echo "MARK guest script ended at uptime $(up) s"
sync
umount /newroot/run/vcan-vm
poweroff -f
""".replace("MARK", MARK)


def build_initramfs(kernel: Kernel, busybox: Path, modules: list[Path], cache: Path) -> Path:
    """Build (or reuse) the initramfs; keyed by everything that goes into it."""
    key = hashlib.sha256()
    for part in [INIT.encode(), busybox.read_bytes(), *(str(m).encode() for m in modules)]:
        key.update(part)
    for m in modules:
        key.update(str(m.stat().st_mtime_ns).encode())
    out = cache / f"initramfs-{kernel.version}-{key.hexdigest()[:12]}.cpio"
    if out.is_file():
        return out
    cpio = Cpio()
    for d in (
        "bin",
        "dev",
        "lib",
        "lib/modules",
        "proc",
        "sys",
        "host",
        "rw",
        "newroot",
        "results",
    ):
        cpio.dir(d)
    cpio.chardev("dev/console", 5, 1)  # init's stdin/stdout before devtmpfs is mounted
    cpio.file("bin/busybox", busybox.read_bytes(), 0o755)
    cpio.symlink("bin/sh", "busybox")
    names = []
    for m in modules:
        name = re.sub(r"\.(xz|zst|gz)$", "", m.name)
        cpio.file(f"lib/modules/{name}", read_module(m))
        names.append(name)
    cpio.file("modules.order", ("\n".join(names) + "\n").encode())
    cpio.file("init", INIT.encode(), 0o755)
    cache.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(f".tmp{os.getpid()}")
    tmp.write_bytes(cpio.finish())
    tmp.replace(out)  # atomic: concurrent runs never see half a file
    for old in cache.glob("initramfs-*.cpio"):  # stale builds (another kernel or init)
        if old != out:
            old.unlink(missing_ok=True)
    return out
