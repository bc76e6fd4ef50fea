#!/usr/bin/env python3
"""Run the pytest tests marked ``vcan`` on a real SocketCAN vcan0 inside a QEMU micro-VM.

Why: this machine's kernel (and CI's) has no CAN support, so the socketcan path can only
run on a kernel we bring ourselves.  The VM boots the installed stock Debian kernel
(``linux-image-amd64``) with a tiny busybox initramfs that loads the virtio, 9p, overlay
and CAN modules, mounts the host's root read-only over 9p under a tmpfs overlay, chroots
into it (so the project's own venv, iproute2 and can-utils are the host's), creates
vcan0 and runs ``python -m pytest -m vcan``.  The exit status comes back on a second,
writable 9p share; the console is streamed to stdout.

Exit status: pytest's own status from inside the VM; 1 if the VM failed to boot, hung,
or pytest selected no test; 2 for bad usage (a missing package or file, bad options).
Standard library only, so it runs with any ``python3``.
"""

from __future__ import annotations

import argparse
import os
import re
import selectors
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

# Modules to load, by name; their dependencies are resolved from modules.dep.
# overlay gives the chroot a writable root; can_bcm serves python-can's send_periodic.
# Not -M microvm: it has no HPET or PM timer, so under TCG a failed PIT calibration of the
# TSC (seen about one boot in three here) leaves the kernel hanging before init.
MODULES = ["virtio_pci", "9pnet_virtio", "9p", "overlay", "can_raw", "can_bcm", "vcan"]
MACHINES = ["pc", "q35"]

# Host environment passed into the guest: OpenBLAS needs these on some CPUs (see env docs).
PASS_ENV = ["OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "CI", "DRILLBENCH_CI"]


_HERE = Path(__file__).resolve().parent
if str(_HERE) not in sys.path:  # run as a script, or loaded from its file (the tests)
    sys.path.insert(0, str(_HERE))

from vcan_image import (  # noqa: E402
    MARK,
    Kernel,
    UsageError,
    build_initramfs,
    find_busybox,
    find_kernel,
    find_qemu,
    resolve_modules,
)

#: The plant's kernel built for a generic x86-64 (the ahead-of-time module is generic; the
#: just-in-time fallback's cache is tuned to the host's CPU and never matches the guest's).
NUMBA_GUEST_ENV = {"NUMBA_CPU_NAME": "generic"}

#: What the warm-up runs: one short paper-a step loop compiles every kernel the tests call.
_WARM_NUMBA = (
    "from bench.config import load_scenario\n"
    "from bench.session.loop import simulate\n"
    "simulate(load_scenario('paper-a'), 0.05)\n"
)


def warm_numba_cache(python: str, cache_dir: Path, timeout_s: float) -> str:
    """Build the plant's kernel on the host into ``cache_dir`` for the guest to load.

    Building it under emulation costs minutes (seconds natively) and would happen again in
    every fresh VM; loading it costs a fraction.  Returns what happened, in
    a few words: a failed warm-up only costs the guest that minute, so it is not an error.
    """
    cache_dir.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, **NUMBA_GUEST_ENV, "NUMBA_CACHE_DIR": str(cache_dir)}
    t0 = time.monotonic()
    try:
        subprocess.run(
            [python, "-c", _WARM_NUMBA], cwd=REPO, env=env, check=True, timeout=timeout_s,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError) as exc:
        return f"numba warm-up failed ({type(exc).__name__}): the guest compiles the kernel"
    return f"numba kernel warm for the guest in {time.monotonic() - t0:.1f} s ({cache_dir})"


def guest_script(
    python: str,
    pytest_args: list[str],
    results: str,
    before: str = "",
    test_timeout: float = 90,
    scale: float = 1.0,
    numba_cache: str = "",
) -> str:
    """The script run inside the chroot: vcan0 up, then pytest; its status to the share."""
    env = {
        "PATH": "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
        "HOME": "/root",
        "LANG": "C.UTF-8",
        "COLUMNS": "120",
        "DRILLBENCH_REQUIRE_VCAN": "1",  # inside the VM a missing vcan0 is a failure
        "DRILLBENCH_IN_VM": "1",
        "DRILLBENCH_TIME_SCALE": f"{scale:.3g}",  # the tests' own waits scale too
        "PYTHONUNBUFFERED": "1",
    }
    # The guest console is a tty: colours only if ours is one too (CI logs stay plain).
    env["TERM"] = os.environ.get("TERM", "dumb") if sys.stdout.isatty() else "dumb"
    env.update({k: os.environ[k] for k in PASS_ENV if k in os.environ})
    if numba_cache:  # writable in the guest (the overlay): a miss is compiled and kept
        env.update({**NUMBA_GUEST_ENV, "NUMBA_CACHE_DIR": numba_cache})
    exports = "\n".join(f"export {k}={shlex.quote(v)}" for k, v in env.items())
    # Bytecode is written (to the tmpfs overlay): the project's modules are then compiled
    # once per VM run, not once per child process, which under emulation costs seconds.
    exports += "\nunset PYTHONDONTWRITEBYTECODE"
    cmd = shlex.join(
        [
            python,
            "-m",
            "pytest",
            "-m",
            "vcan",
            "-v",
            f"--junitxml={results}/junit.xml",
            "-o",
            "junit_family=xunit1",  # keeps record_property (the ping-pong's round-trip times)
            "-o",
            # pytest-timeout: a hung test fails with its stack and the others still run,
            # instead of the VM deadline cutting the run short with no report.
            f"timeout={test_timeout:g}",
            *pytest_args,
        ]
    )
    r = shlex.quote(results)
    return f"""set -u
{exports}
up() {{ cut -d' ' -f1 /proc/uptime; }}
fail() {{ echo "{MARK} FAILED: $*"; exit 1; }}
command -v ip >/dev/null || fail "no ip command in the host root: install iproute2"
ip link add dev vcan0 type vcan || fail "ip link add dev vcan0 type vcan"
ip link set up vcan0 || fail "ip link set up vcan0"
ip -details link show vcan0
echo "{MARK} vcan0 up at uptime $(up) s; running: {cmd}"
cd {shlex.quote(str(REPO))} || fail "cd {REPO}"
{before}
{cmd}
rc=$?
echo "$rc" > {r}/rc.tmp && mv {r}/rc.tmp {r}/rc
echo "{MARK} pytest exit status $rc at uptime $(up) s"
"""


def vcan_test_files(python: str) -> list[str]:
    """Files that hold tests marked vcan, collected on the host.

    Why: collecting the whole suite imports every module, which takes about a second here
    and a minute under emulation.  Empty if the host collection fails or finds nothing:
    the VM then collects everything itself and reports that error or "no test" there.
    """
    try:
        proc = subprocess.run(
            [
                python,
                "-m",
                "pytest",
                "--collect-only",
                "-q",
                "-m",
                "vcan",
                "-p",
                "no:cacheprovider",
            ],
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired):
        return []
    if proc.returncode != 0:
        return []
    files = {line.split("::", 1)[0] for line in proc.stdout.splitlines() if "::" in line}
    # tests/vcan/ first: its quick checks of vcan0 itself report even if a later test hangs.
    return sorted(files, key=lambda f: (not f.startswith("tests/vcan/"), f))


# --------------------------------------------------------------------------- running


def qemu_command(
    qemu: str, kernel: Kernel, initrd: Path, results: Path, args: argparse.Namespace
) -> list[str]:
    fs_dev = "virtio-9p-pci"
    append = (
        "console=ttyS0 quiet loglevel=3 panic=-1 mitigations=off nokaslr "
        "random.trust_cpu=on tsc=reliable rdinit=/init"
    )
    return [
        qemu, "-M", args.machine,
        "-accel", "tcg",  # KVM guests hang at boot on this host; TCG boots in seconds
        "-cpu", args.cpu,
        "-m", args.memory, "-smp", str(args.smp),
        "-nodefaults", "-no-user-config", "-display", "none", "-no-reboot",
        "-serial", "stdio", "-monitor", "none",
        "-nic", "none",  # the VM needs no network, and must send none
        "-kernel", str(kernel.image), "-initrd", str(initrd), "-append", append,
        "-fsdev", "local,id=hostroot,path=/,security_model=none,readonly=on,multidevs=remap",
        "-device", f"{fs_dev},fsdev=hostroot,mount_tag=hostroot",
        "-fsdev", f"local,id=results,path={results},security_model=none",
        "-device", f"{fs_dev},fsdev=results,mount_tag=results",
    ]  # fmt: skip


class Console:
    """Streams the VM's serial console to stdout and a log file, noting marker times."""

    def __init__(self, log: Path, echo: bool) -> None:
        self.log = log.open("w", encoding="utf-8", errors="replace")
        self.echo = echo
        self.lines: list[str] = []
        self.partial = b""

    def feed(self, data: bytes) -> list[str]:
        self.partial += data
        *done, self.partial = self.partial.split(b"\n")
        out = []
        for raw in done:
            line = raw.decode("utf-8", "replace").rstrip("\r")
            self.lines.append(line)
            self.log.write(line + "\n")
            if self.echo:
                sys.stdout.write(line + "\n")
            out.append(line)
        self.log.flush()
        if self.echo:
            sys.stdout.flush()
        return out

    def close(self) -> None:
        if self.partial:
            self.feed(b"\n")
        self.log.close()


#: A line pytest -v prints when a test ends: the run is making progress.
_TEST_DONE = re.compile(r"::\S+ (PASSED|FAILED|ERROR|SKIPPED|XFAIL|XPASS)\b")


def run_vm(
    cmd: list[str],
    console: Console,
    boot_timeout: float,
    timeout: float,
    progress_timeout: float | None = None,
    hard_timeout: float | None = None,
) -> tuple[str, dict[str, float]]:
    """Run QEMU until it exits or a deadline passes; returns (outcome, marker times).

    Past ``timeout`` a run whose tests are still ending (one within the last
    ``progress_timeout`` s) goes on, up to ``hard_timeout``: load that came after the
    budget was measured slows a run down without hanging it.  A run that has gone quiet
    is stopped at ``timeout``.
    """
    t0 = time.monotonic()
    times: dict[str, float] = {}
    last_test = t0
    proc = subprocess.Popen(
        cmd,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    assert proc.stdout is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    outcome = "exited"
    try:
        while True:
            now = time.monotonic() - t0
            if "root" not in times and now > boot_timeout:
                outcome = f"did not boot within {boot_timeout:.0f} s"
                break
            if now > timeout:
                still_going = (
                    progress_timeout is not None
                    and hard_timeout is not None
                    and now <= hard_timeout
                    and time.monotonic() - last_test <= progress_timeout
                )
                if not still_going:
                    quiet = time.monotonic() - last_test
                    outcome = (
                        f"did not finish within {now:.0f} s (budget {timeout:.0f} s; "
                        f"no test had ended for {quiet:.0f} s)"
                    )
                    break
                times.setdefault("extended", now)
                times.setdefault("budget", timeout)
            if not sel.select(timeout=0.5):
                continue
            data = os.read(proc.stdout.fileno(), 65536)
            if not data:
                break  # QEMU closed its output: it is exiting
            for line in console.feed(data):
                if _TEST_DONE.search(line):
                    last_test = time.monotonic()
                if MARK not in line:
                    continue
                stamp = time.monotonic() - t0
                if "init started" in line:
                    times.setdefault("init", stamp)
                elif "root ready" in line:
                    times.setdefault("root", stamp)
                elif "vcan0 up" in line:
                    times.setdefault("vcan", stamp)
                elif "pytest exit status" in line:
                    times.setdefault("pytest", stamp)
    finally:
        sel.close()
        if proc.poll() is None and outcome == "exited":
            try:
                proc.wait(timeout=20)  # output closed: give QEMU a moment to exit
            except subprocess.TimeoutExpired:
                outcome = "hung at power-off"
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        rest = proc.stdout.read()
        if rest:
            console.feed(rest)
        proc.stdout.close()
    times["total"] = time.monotonic() - t0
    return outcome, times


def junit_summary(path: Path) -> tuple[dict[str, int], list[str]]:
    """Counts and per-test lines (with recorded properties) from pytest's junit XML."""
    counts = {"passed": 0, "failed": 0, "skipped": 0, "errors": 0}
    lines: list[str] = []
    if not path.is_file():
        return counts, lines
    for case in ET.parse(path).getroot().iter("testcase"):
        kinds = {child.tag for child in case}
        if "error" in kinds:
            state = "errors"
        elif "failure" in kinds:
            state = "failed"
        elif "skipped" in kinds:
            state = "skipped"
        else:
            state = "passed"
        counts[state] += 1
        props = [f"{p.get('name')}={p.get('value')}" for p in case.iter("property")]
        name = "::".join(x for x in (case.get("classname"), case.get("name")) if x)
        lines.append(
            f"  {state.upper():7} {name} ({float(case.get('time', 0)):.2f} s)"
            + (f"  [{', '.join(props)}]" if props else "")
        )
    return counts, lines


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="scripts/vcan_vm.py",
        description="Run the pytest tests marked vcan inside a QEMU VM with a real vcan0.",
        epilog="Arguments after -- go to pytest (e.g. -- -k pingpong). "
        "Exit status: pytest's; 1 VM failure or no test selected; 2 bad usage.",
    )
    p.add_argument("--kernel", help="kernel image (default: newest /boot/vmlinuz-* with modules)")
    p.add_argument("--python", help="guest interpreter (default: the repo's .venv/bin/python)")
    p.add_argument(
        "--machine",
        default="pc",
        choices=MACHINES,
        help="QEMU machine type (default: pc)",
    )
    p.add_argument("--cpu", default="max", help="QEMU CPU model (default: max)")
    p.add_argument("--memory", default="2G", help="VM memory (default: 2G)")
    p.add_argument("--smp", type=int, default=2, help="VM CPUs (default: 2)")
    p.add_argument(
        "--boot-timeout",
        type=float,
        help="seconds until the VM's root must be ready, else one retry (default: 45, "
        "times the machine's scale)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        help="seconds for the whole VM part, retry included (default: 220, times the "
        "machine's scale)",
    )
    p.add_argument(
        "--test-timeout",
        type=float,
        help="pytest-timeout for each test in the VM, in seconds (default: 90, times the "
        "machine's scale)",
    )
    p.add_argument(
        "--cache",
        default=str(REPO / ".ci" / "vm-cache"),
        help="initramfs cache and run folders (default: .ci/vm-cache)",
    )
    p.add_argument(
        "--scale",
        type=float,
        help="multiply the default budgets by this (default: measured: how much slower and "
        "busier this machine is than the one they were set on, 1 to 5)",
    )
    p.add_argument("--keep", action="store_true", help="keep the run folder even on success")
    p.add_argument("--quiet", action="store_true", help="print the console only if the run fails")
    p.add_argument(
        "--before", default="", help="shell command run in the VM before pytest (for diagnostics)"
    )
    p.add_argument("pytest_args", nargs="*", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.scale is not None and args.scale <= 0:
        p.error("--scale must be positive")
    given = [x for x in (args.timeout, args.boot_timeout, args.test_timeout) if x is not None]
    if min([args.smp, *given]) <= 0:
        p.error("--smp, --timeout, --boot-timeout and --test-timeout must be positive")
    return args


#: The budgets on the reference machine, s (scaled by :func:`machine_scale`).
DEFAULT_BUDGETS_S = {"timeout": 220.0, "boot_timeout": 45.0, "test_timeout": 90.0}


def apply_scale(args: argparse.Namespace) -> float:
    """Fill in the budgets not given: the defaults times the machine's scale."""
    scale = args.scale if args.scale is not None else machine_scale()
    for name, default in DEFAULT_BUDGETS_S.items():
        if getattr(args, name) is None:
            setattr(args, name, default * scale)
    return scale


#: Wall time of :func:`_calibration_s`'s loop on the machine the default budgets were set
#: on (a quiet 2-core VM, 2026-12-21: 0.19-0.22 s of CPU), s.
REFERENCE_CALIBRATION_S = 0.2
#: The budgets never grow beyond this factor (a machine this slow needs --timeout).
MAX_SCALE = 5.0


def _calibration_s() -> float:
    """Wall time of a fixed pure-Python loop: how fast and how busy this machine is now."""
    t0 = time.perf_counter()
    s = 0
    for i in range(3_000_000):
        s += i * i % 7
    return time.perf_counter() - t0


def machine_scale() -> float:
    """How much longer than on the reference machine things take here now (≥ 1): the
    slowest of three calibration loops over :data:`REFERENCE_CALIBRATION_S` (the load of a
    shared machine comes and goes: the budget takes its worse moments)."""
    slowest = max(_calibration_s() for _ in range(3))
    return min(MAX_SCALE, max(1.0, slowest / REFERENCE_CALIBRATION_S))


def _on_sigterm(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)  # unwinds through run_vm, which then kills QEMU


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    signal.signal(signal.SIGTERM, _on_sigterm)
    say = lambda msg: print(f"vcan-vm: {msg}", flush=True)  # noqa: E731
    scale = apply_scale(args)
    say(
        f"budgets x{scale:.2f} (this machine now against the reference): whole run "
        f"{args.timeout:.0f} s, boot {args.boot_timeout:.0f} s, each test {args.test_timeout:.0f} s"
    )
    try:
        qemu = find_qemu()
        busybox = find_busybox()
        kernel = find_kernel(args.kernel)
        modules = resolve_modules(kernel.modules_dir, MODULES)
        python = args.python or str(REPO / ".venv" / "bin" / "python")
        if not os.access(python, os.X_OK):
            raise UsageError(
                f"{python} not found: create the venv (python3 -m venv .venv && "
                ".venv/bin/pip install -e '.[test]') or pass --python"
            )
        cache = Path(args.cache).resolve()
        t_build = time.monotonic()
        initrd = build_initramfs(kernel, busybox, modules, cache)
        t_build = time.monotonic() - t_build
    except UsageError as exc:
        print(f"vcan-vm: error: {exc}", file=sys.stderr)
        return 2

    say(
        f"kernel {kernel.version}, {len(modules)} modules, initramfs {initrd.name} "
        f"({t_build:.2f} s), machine {args.machine}"
    )
    pytest_args = args.pytest_args
    if not pytest_args:  # an explicit selection after -- is the user's to make
        files = vcan_test_files(python)
        say(f"tests marked vcan are in: {' '.join(files) or '(host collection failed)'}")
        pytest_args = files
        # Loading hypothesis's pytest plugin costs ~17 s under emulation (1 s natively):
        # leave it out when no vcan test file uses hypothesis.
        if files and not any("hypothesis" in (REPO / f).read_text() for f in files):
            pytest_args = ["-p", "no:hypothesispytest", *files]
    deadline = time.monotonic() + args.timeout
    numba_cache = cache / "numba"
    say(warm_numba_cache(python, numba_cache, args.boot_timeout))
    for attempt in (1, 2):
        run_dir = Path(tempfile.mkdtemp(prefix="run-", dir=cache))
        guest = "/run/vcan-vm"  # where init mounts the results share inside the chroot
        script = guest_script(
            python, pytest_args, guest, args.before, args.test_timeout, scale, str(numba_cache)
        )
        (run_dir / "guest.sh").write_text(script)
        cmd = qemu_command(qemu, kernel, initrd, run_dir, args)
        say(f"booting (attempt {attempt}, run folder {run_dir}): {shlex.join(cmd)}")
        console = Console(run_dir / "console.log", echo=not args.quiet)
        left = deadline - time.monotonic()
        # Tests still ending past the budget may go on to twice it (pytest-timeout ends a
        # hung test within --test-timeout, so a quiet console that long is a hang).
        outcome, times = run_vm(
            cmd, console, min(args.boot_timeout, left), left, args.test_timeout, left + args.timeout
        )
        console.close()
        # A boot that hangs before any test ran is retried once (a TCG timing flake);
        # a VM that exits on its own, or hangs later, is a real failure.
        if attempt == 1 and outcome.startswith("did not boot") and "root" not in times:
            say(f"the VM {outcome}; console tail, then one retry:")
            print("\n".join(console.lines[-40:]), flush=True)
            continue
        break

    rc_file = run_dir / "rc"
    rc_text = rc_file.read_text().strip() if rc_file.is_file() else ""
    counts, lines = junit_summary(run_dir / "junit.xml")
    if lines:
        say("tests run inside the VM:")
        for line in lines:
            print(line)
    labels = {
        "init": "kernel booted",
        "root": "root ready",
        "vcan": "vcan0 up",
        "pytest": "pytest done",
    }
    phases = [f"{label} {times[k]:.1f} s" for k, label in labels.items() if k in times]
    seen = ", ".join(phases) or "no progress marker seen"
    say(f"timing since QEMU start: {seen}; total VM wall time {times['total']:.1f} s")
    if "extended" in times:
        say(
            f"past the VM's {times['budget']:.0f} s budget with tests still ending: went on "
            f"(up to twice it); this machine is slower now than when the budget was measured"
        )

    if outcome != "exited" or not rc_text.isdigit():
        reason = outcome if outcome != "exited" else "stopped without reporting a status"
        if args.quiet:
            print("\n".join(console.lines))
        else:
            say("console tail:")
            print("\n".join(console.lines[-40:]))
        say(f"FAILED: the VM {reason}; console log kept at {run_dir / 'console.log'}")
        return 1
    rc = int(rc_text)
    total = sum(counts.values())
    say(
        f"{counts['passed']} passed, {counts['failed'] + counts['errors']} failed, "
        f"{counts['skipped']} skipped in the VM (pytest exit status {rc})"
    )
    if rc == 5 or (rc == 0 and total == 0):
        say("FAILED: pytest selected no test marked vcan")
        rc = 1
    if args.quiet and rc != 0:
        print("\n".join(console.lines))
    if rc == 0 and not args.keep:
        shutil.rmtree(run_dir, ignore_errors=True)
    else:
        say(f"run folder kept: {run_dir}")
    return rc


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:  # run_vm has already killed QEMU on the way out
        print("vcan-vm: interrupted", file=sys.stderr)
        sys.exit(130)
