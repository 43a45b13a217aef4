#!/usr/bin/env python3
"""Run one command inside a throwaway QEMU guest whose kernel has a real vcan0.

    python3 hil_tests/qemu_vcan.py -- python3 -m pytest -q hil_tests

For machines whose own kernel has no SocketCAN (``socket.AF_CAN`` fails with errno 97), as
ours and CI's. Everything comes from the package registry and stays under the cache
directory (``.cache/qemu-vcan`` in the repository; ``--cache`` to move it); nothing is
installed system-wide:

- ``apt-get download`` of a stock Debian kernel (linux-image-*-amd64: can, can-raw, vcan,
  9p and virtio modules) and ``apt-get install --download-only`` of qemu-system-x86,
  busybox-static and can-utils with the libraries this system lacks; ``dpkg-deb -x``.
- A small initramfs (busybox, the modules in dependency order, an init script) that mounts
  the host's / read-only over virtio-9p, the repository read-write at its own path, fresh
  proc/sys/dev and a tmpfs /tmp (Unix sockets fail on 9p), brings up lo, creates vcan0,
  vcan1 and vcan2, chroots into the host's /, runs the command in the repository, writes
  its exit status to a shared file and powers off. That status is this script's.

``/dev/kvm`` here cannot run a stock kernel, so QEMU runs under TCG: boot takes seconds and
guest code runs 25-45x slower than the host. Good for function, not for timing.
"""

from __future__ import annotations

import argparse
import gzip
import io
import os
import re
import shlex
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("qemu-system-x86", "busybox-static", "can-utils")
MODULES = ("vcan", "can-raw", "9p", "9pnet_virtio", "virtio_pci")
VCANS = ("vcan0", "vcan1", "vcan2")


class GuestError(RuntimeError):
    pass


def say(msg: str) -> None:
    print(f"qemu_vcan: {msg}", file=sys.stderr, flush=True)


def run(cmd: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, check=True, text=True, capture_output=True, **kw)  # type: ignore[call-overload]


def kernel_package() -> str:
    """The versioned image the linux-image-amd64 metapackage points to."""
    out = run(["apt-cache", "depends", "linux-image-amd64"]).stdout
    for line in out.splitlines():
        m = re.match(r"\s*Depends:\s*(linux-image-\S+-amd64)\s*$", line)
        if m:
            return m.group(1)
    raise GuestError("apt-cache knows no linux-image-amd64 (run apt-get update)")


def fetch(cache: Path) -> None:
    """Download and unpack once; later runs reuse the cache."""
    root, kroot = cache / "root", cache / "kernel"
    if (root / "usr/bin/qemu-system-x86_64").exists() and any(kroot.glob("boot/vmlinuz-*")):
        return
    debs = cache / "debs"
    (debs / "partial").mkdir(parents=True, exist_ok=True)
    try:
        kernel = kernel_package()
        say(f"fetching {kernel} and {', '.join(PACKAGES)} (about 90 MB, once)")
        run(["apt-get", "download", kernel], cwd=debs)
        run(["apt-get", "install", "--download-only", "--no-install-recommends", "-y", "-q",
             "-o", f"Dir::Cache::archives={debs}", *PACKAGES])
    except subprocess.CalledProcessError as err:
        raise GuestError(f"{' '.join(err.cmd)} failed:\n{err.stderr}") from err
    shutil.rmtree(root, ignore_errors=True)
    shutil.rmtree(kroot, ignore_errors=True)
    for deb in sorted(debs.glob("*.deb")):
        run(["dpkg-deb", "-x", str(deb), str(kroot if deb.name.startswith("linux-image")
                                              else root)])


def module_paths(kroot: Path) -> list[Path]:
    """MODULES and what they depend on, dependencies first (no modules.dep: depmod never
    ran, so read each module's own ``depends=`` from its .modinfo)."""
    found: dict[str, Path] = {}
    for path in kroot.glob("lib/modules/*/kernel/**/*.ko*"):
        found[path.name.split(".ko")[0].replace("-", "_")] = path
    ordered: list[Path] = []

    def visit(name: str, trail: tuple[str, ...]) -> None:
        key = name.replace("-", "_")
        path = found.get(key)
        if path is None:
            return  # built into the kernel
        if path in ordered or key in trail:
            return
        data = path.read_bytes()
        if path.suffix == ".xz":
            import lzma

            data = lzma.decompress(data)
        m = re.search(rb"depends=([^\x00]*)\x00", data)
        for dep in (m.group(1).decode().split(",") if m and m.group(1) else []):
            visit(dep, (*trail, key))
        ordered.append(path)

    for name in MODULES:
        if name.replace("-", "_") not in found:
            raise GuestError(f"the kernel package has no module {name}")
        visit(name, ())
    return ordered


INIT = r"""#!/bin/sh
export PATH=/bin
mount -t proc proc /proc
mount -t sysfs sysfs /sys
mount -t devtmpfs devtmpfs /dev
for m in $(cat /modules.order); do
  insmod "/modules/$m" 2>/dev/null || echo "init: insmod $m failed"
done
mkdir -p /host
# cache=loose: the guest caches what it read (imports stat and read thousands of files)
O9P=trans=virtio,version=9p2000.L,cache=loose,msize=524288
mount -t 9p -o "$O9P,ro" hostroot /host || poweroff -f
mount -t proc proc /host/proc
mount -t sysfs sysfs /host/sys
mount -t devtmpfs devtmpfs /host/dev
mkdir -p /host/dev/pts /host/dev/shm 2>/dev/null
mount -t devpts devpts /host/dev/pts
mount -t tmpfs tmpfs /host/dev/shm
mount -t tmpfs tmpfs /host/tmp
mount -t tmpfs tmpfs /host/run
# the repository last: it may lie under /tmp, now a tmpfs of the guest's
mkdir -p "/host@WORK@" 2>/dev/null
mount -t 9p -o "$O9P" work "/host@WORK@" || poweroff -f
ip link set lo up
for v in @VCANS@; do
  ip link add dev "$v" type vcan 2>/dev/null || chroot /host /sbin/ip link add dev "$v" type vcan
  ip link set "$v" up 2>/dev/null || chroot /host /sbin/ip link set "$v" up
done
echo "init: guest up, $(ls /sys/class/net | tr '\n' ' ')"
chroot /host /bin/sh -c 'cd "@WORK@" && exec sh "@RUN@/cmd.sh"' </dev/console >/dev/console 2>&1
echo $? > "/host@RUN@/status"
sync
poweroff -f
"""


def cpio_newc(entries: list[tuple[str, int, bytes]]) -> bytes:
    """A newc cpio archive of (name, mode, data); directories have mode 0o040755."""
    out = io.BytesIO()
    for ino, (name, mode, data) in enumerate([*entries, ("TRAILER!!!", 0, b"")], start=1):
        raw = name.encode() + b"\0"
        header = "070701" + "".join(f"{v:08x}" for v in (
            ino, mode, 0, 0, 1, 0, len(data), 0, 0, 0, 0, len(raw), 0))
        out.write(header.encode() + raw)
        out.write(b"\0" * (-(110 + len(raw)) % 4))
        out.write(data)
        out.write(b"\0" * (-len(data) % 4))
    return out.getvalue()


def build_initramfs(cache: Path, run_dir: Path) -> Path:
    kroot, root = cache / "kernel", cache / "root"
    busybox = root / "bin/busybox"
    if not busybox.exists():
        raise GuestError(f"{busybox} missing: delete {cache} and rerun")
    modules = module_paths(kroot)
    init = (INIT.replace("@WORK@", str(ROOT)).replace("@RUN@", str(run_dir))
            .replace("@VCANS@", " ".join(VCANS)))
    entries: list[tuple[str, int, bytes]] = [(d, 0o040755, b"") for d in
                                            ("bin", "dev", "proc", "sys", "modules", "tmp")]
    entries.append(("bin/busybox", 0o100755, busybox.read_bytes()))
    for applet in ("sh", "mount", "insmod", "ip", "mkdir", "cat", "echo", "chroot", "sync",
                   "poweroff", "ls", "tr"):
        entries.append((f"bin/{applet}", 0o120777, b"busybox"))  # symlinks
    for path in modules:
        entries.append((f"modules/{path.name}", 0o100644, path.read_bytes()))
    entries.append(("modules.order", 0o100644,
                    "\n".join(p.name for p in modules).encode() + b"\n"))
    entries.append(("init", 0o100755, init.encode()))
    target = run_dir / "initramfs.cpio.gz"
    target.write_bytes(gzip.compress(cpio_newc(entries), compresslevel=1))
    return target


def boot(cache: Path, command: list[str], timeout_s: float, memory_mb: int, cpus: int) -> int:
    run_dir = cache / "run"
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    if not str(run_dir).startswith(str(ROOT) + os.sep):
        raise GuestError(f"the cache must lie inside the repository ({ROOT}): the guest "
                         "writes the exit status through the repository's share")
    env = {"PATH": f"{cache / 'root/usr/bin'}:{os.environ.get('PATH', '/usr/bin:/bin')}",
           "HOME": "/tmp", "PYTHONDONTWRITEBYTECODE": "1", "PLATOON_HIL_GUEST": "1",
           "LANG": "C.UTF-8"}
    for key in ("VIRTUAL_ENV", "PYTHONPATH"):
        if key in os.environ:
            env[key] = os.environ[key]
    (run_dir / "cmd.sh").write_text(
        "".join(f"export {k}={shlex.quote(v)}\n" for k, v in env.items())
        + shlex.join(command) + "\n")
    initrd = build_initramfs(cache, run_dir)
    kernel = next((cache / "kernel").glob("boot/vmlinuz-*"))
    root = cache / "root"
    share = "security_model=none,multidevs=remap"
    qemu = [str(root / "usr/bin/qemu-system-x86_64"), "-machine", "q35", "-accel", "tcg",
            "-cpu", "max", "-smp", str(cpus), "-m", str(memory_mb), "-nographic",
            "-no-reboot", "-L", str(root / "usr/share/qemu"),
            "-L", str(root / "usr/share/seabios"), "-kernel", str(kernel), "-initrd",
            str(initrd), "-append", "console=ttyS0 panic=-1 quiet loglevel=3",
            "-virtfs", f"local,path=/,mount_tag=hostroot,{share},readonly=on",
            "-virtfs", f"local,path={ROOT},mount_tag=work,{share}"]
    libs = ":".join(str(root / d) for d in ("usr/lib/x86_64-linux-gnu", "lib/x86_64-linux-gnu"))
    qenv = {**os.environ, "LD_LIBRARY_PATH": libs}
    say(f"booting {kernel.name} under TCG ({cpus} vCPUs, {memory_mb} MB): {shlex.join(command)}")
    t0 = time.monotonic()
    try:
        subprocess.run(qemu, env=qenv, stdin=subprocess.DEVNULL, timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired:
        raise GuestError(f"the guest ran past {timeout_s:.0f} s") from None
    status = run_dir / "status"
    if not status.exists():
        raise GuestError("the guest powered off without reporting an exit status "
                         "(see its console above)")
    rc = int(status.read_text().strip() or "1")
    say(f"guest command exited {rc} after {time.monotonic() - t0:.0f} s")
    return rc


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache", type=Path, default=ROOT / ".cache" / "qemu-vcan")
    parser.add_argument("--timeout-s", type=float, default=1800.0)
    parser.add_argument("--memory-mb", type=int, default=3072)
    parser.add_argument("--cpus", type=int, default=2)
    parser.add_argument("command", nargs=argparse.REMAINDER)
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("give the command to run in the guest, after --")
    try:
        fetch(args.cache.resolve())
        return boot(args.cache.resolve(), command, args.timeout_s, args.memory_mb, args.cpus)
    except GuestError as err:
        say(str(err))
        return 3


if __name__ == "__main__":
    sys.exit(main())
