"""Runs a test binary on an emulated processor with AVX-512, where this one has none.

The renderer picks its lanes' instruction set at run time, and its AVX-512
lockstep must give the same bits as the one-path estimator, like every other
lockstep (crates/render/tests/lockstep.rs). On a processor without AVX-512
that test skips it. This script runs the test on Bochs's Skylake-X model,
which executes AVX-512 (F, CD, BW, DQ, VL) in software, under a Linux kernel
from Debian's packages, with the test binary, the libraries it links and the
files it reads in an initramfs at the paths the test reads them from.

    python3 bench/avx512_emulated.py fetch
    python3 bench/avx512_emulated.py test render lockstep --with scenes/cornell-box

`fetch` puts Debian's kernel into the cache (apt-get download) and builds
Bochs 3.0 there from Debian's source archive, with two fixes (BOCHS_FIXES),
each of an instruction that LLVM's AVX-512 code for the renderer uses and
Bochs 3.0 gets wrong: an EVEX gather or scatter whose index register is one
of zmm16-31 raises #UD (the register's fifth bit, EVEX.V', is counted again
as an unused EVEX.vvvv that must be zero), and KSHIFTLW and KSHIFTRW by 15
give zero (fixed upstream in bochs-emu/Bochs#844, after 3.0).
`test` builds the integration test TEST of the workspace package PACKAGE
(`cargo test --profile PROFILE --locked --no-run`, with the caller's
RUSTFLAGS), boots the emulated machine with it and exits with the test's
status; the machine runs the test with SPPKIT_NO_SKIPS set, so a skip
inside it fails. The default profile is Cargo's `test`; `make test` checks
the release build and `make`'s own (docs/DESIGN.md, "The AVX-512 lockstep
is checked on an emulated processor"). Where this processor has AVX-512 the
script runs the same build on it natively instead. It needs Debian's bochsbios,
vgabios, isolinux, syslinux-common, xorriso, busybox-static and cpio, and a
C++ compiler for `fetch` (.ci/run installs them); without them it skips,
visibly.

The emulator is slow: a run of the lockstep test's AVX-512 part takes a
minute or two, most of it the kernel's boot.
"""

import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
import urllib.request

sys.path.insert(0, os.path.dirname(__file__))
from skips import skip  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_CACHE = os.path.join(os.path.expanduser("~"), ".cache", "sppkit-avx512-emulated")
KERNEL_NAME = "vmlinuz"

BOCHS_SOURCE = "http://deb.debian.org/debian/pool/main/b/bochs/bochs_3.0+dfsg.orig.tar.xz"
BOCHS_SOURCE_SHA256 = "78f6c73d4a6472d5130a87ab9dc306d02c7c71ed8e25b3a8ef642e2a7acd282b"
BOCHS_CONFIGURE = ["--enable-x86-64", "--enable-avx", "--enable-evex", "--enable-cpu-level=6",
                   "--enable-all-optimizations", "--with-nogui", "--without-x11", "--without-term", "--disable-usb"]
# Each fix: a source file, a text that occurs there once, and what replaces it.
BOCHS_FIXES = [
    # The VSIB operand takes EVEX.V' as its index register's fifth bit (the
    # SDM's EVEX encoding of VSIB), and the check that an instruction without
    # a vvvv operand has vvvv zero must then see vvvv alone.
    ("cpu/decoder/fetchdecode32.cc",
     "      i->setSibIndex(i->sibIndex() | (vvv & 0x10));\n",
     "      i->setSibIndex(i->sibIndex() | (vvv & 0x10));\n      vvv &= 0xf;\n"),
    # The SDM's KSHIFTLW and KSHIFTRW shift for counts up to 15 and clear the
    # mask above; LLVM isolates a mask bit with a shift by 15.
    ("cpu/avx/avx512_mask16.cc",
     "  if (count < 15)\n    opmask = BX_READ_16BIT_OPMASK(i->src()) << count;\n",
     "  if (count < 16)\n    opmask = BX_READ_16BIT_OPMASK(i->src()) << count;\n"),
    ("cpu/avx/avx512_mask16.cc",
     "  if (count < 15)\n    opmask = BX_READ_16BIT_OPMASK(i->src()) >> count;\n",
     "  if (count < 16)\n    opmask = BX_READ_16BIT_OPMASK(i->src()) >> count;\n"),
]
# Named by its source, configuration and fixes, so that a cached build of another recipe is not taken for it.
BOCHS_NAME = "bochs-3.0-" + hashlib.sha256(
    json.dumps([BOCHS_SOURCE_SHA256, BOCHS_CONFIGURE, BOCHS_FIXES]).encode()).hexdigest()[:12]

# Bochs's firmware, its CD boot loader and the static shell of the initramfs.
BIOS = "/usr/share/bochs/BIOS-bochs-latest"
VGA_BIOS = "/usr/share/vgabios/vgabios.bin"
ISOLINUX = "/usr/lib/ISOLINUX/isolinux.bin"
LDLINUX = "/usr/lib/syslinux/modules/bios/ldlinux.c32"
BUSYBOX = "/bin/busybox"
TOOLS = ["xorriso", "cpio", "ldd", "objcopy"]

# Bochs reports the compacted XSAVE area's size as the standard one's, so
# Linux, finding them inconsistent, turns XSAVE and with it AVX off. Clearing
# XSAVEC and XSAVES (feature bits 10*32+1 and 10*32+3) makes it save in the
# standard format, whose size Bochs reports correctly.
KERNEL_ARGUMENTS = "console=ttyS0 loglevel=4 rdinit=/init mitigations=off clearcpuid=321,323"
GUEST_NEEDS = ["avx512f", "avx512bw", "avx512dq", "avx512vl", "avx2", "fma"]

EXIT_MARKER = "sppkit emulated test exit status:"
FEATURES_MARKER = "sppkit emulated processor:"


def host_has_avx512():
    with open("/proc/cpuinfo") as cpuinfo:
        return re.search(r"\bavx512f\b", cpuinfo.read()) is not None


def fetch(cache):
    """Debian's current kernel for amd64 and a Bochs built from source, into the cache, where missing."""
    os.makedirs(cache, exist_ok=True)
    for name, make in ((KERNEL_NAME, fetch_kernel), (BOCHS_NAME, build_bochs)):
        if os.path.exists(os.path.join(cache, name)):
            print(f"{cache}/{name} is there")
        else:
            make(cache)


def fetch_kernel(cache):
    depends = subprocess.run(["apt-cache", "depends", "linux-image-amd64"], capture_output=True, text=True,
                             check=True).stdout
    package = re.search(r"Depends: (linux-image-\S+)", depends)
    if package is None:
        sys.exit(f"apt-cache names no kernel package for linux-image-amd64:\n{depends}")
    with tempfile.TemporaryDirectory() as work:
        subprocess.run(["apt-get", "download", package.group(1)], cwd=work, check=True)
        deb = next(name for name in os.listdir(work) if name.endswith(".deb"))
        subprocess.run(["dpkg-deb", "-x", os.path.join(work, deb), os.path.join(work, "unpacked")], check=True)
        boot = os.path.join(work, "unpacked", "boot")
        image = next(name for name in os.listdir(boot) if name.startswith("vmlinuz"))
        install(os.path.join(boot, image), os.path.join(cache, KERNEL_NAME))
    print(f"{package.group(1)} ({image}) in {cache}")


def build_bochs(cache):
    with tempfile.TemporaryDirectory() as work:
        archive = os.path.join(work, "bochs.tar.xz")
        urllib.request.urlretrieve(BOCHS_SOURCE, archive)
        with open(archive, "rb") as source:
            digest = hashlib.sha256(source.read()).hexdigest()
        if digest != BOCHS_SOURCE_SHA256:
            sys.exit(f"{BOCHS_SOURCE}: sha256 {digest}, not the {BOCHS_SOURCE_SHA256} this script was written for")
        with tarfile.open(archive) as tar:
            tar.extractall(work, filter="data")
        source = os.path.join(work, "bochs-3.0")
        for relative, wrong, right in BOCHS_FIXES:
            path = os.path.join(source, relative)
            with open(path) as code:
                text = code.read()
            if text.count(wrong) != 1:
                sys.exit(f"{path}: the code to fix is not there once:\n{wrong}")
            with open(path, "w") as code:
                code.write(text.replace(wrong, right))
        build = os.path.join(work, "build")
        os.makedirs(build)
        subprocess.run([os.path.join(source, "configure")] + BOCHS_CONFIGURE, cwd=build, check=True,
                       stdout=subprocess.DEVNULL)
        subprocess.run(["make", f"-j{os.cpu_count()}"], cwd=build, check=True, stdout=subprocess.DEVNULL)
        install(os.path.join(build, "bochs"), os.path.join(cache, BOCHS_NAME))
    print(f"Bochs 3.0 with the fixes of BOCHS_FIXES in {cache}/{BOCHS_NAME}")


def install(source, destination):
    """Copies `source` to `destination` by a rename, so that a killed fetch leaves no half file."""
    partial = destination + ".partial"
    shutil.copyfile(source, partial)
    shutil.copymode(source, partial)
    os.replace(partial, destination)


def missing_prerequisites(cache):
    missing = [tool for tool in TOOLS if shutil.which(tool) is None]
    missing += [path for path in (BIOS, VGA_BIOS, ISOLINUX, LDLINUX, BUSYBOX) if not os.path.exists(path)]
    for name in (KERNEL_NAME, BOCHS_NAME):
        if not os.path.exists(os.path.join(cache, name)):
            missing.append(f"{cache}/{name} (python3 bench/avx512_emulated.py fetch)")
    return missing


def build_test(package, test, profile):
    """The path of the test's executable, built in Cargo's `profile`."""
    cargo = os.environ.get("CARGO", "cargo")
    built = subprocess.run([cargo, "test", "--profile", profile, "--locked", "-p", package, "--test", test,
                            "--no-run", "--message-format=json"], cwd=REPO, capture_output=True, text=True)
    if built.returncode != 0:
        sys.exit(f"cargo could not build the test {package}:{test}:\n{built.stderr[-4000:]}")
    for line in built.stdout.splitlines():
        message = json.loads(line)
        if (message.get("reason") == "compiler-artifact" and message.get("executable")
                and message["target"]["name"] == test and "test" in message["target"]["kind"]):
            return message["executable"], os.path.dirname(message["manifest_path"])
    sys.exit(f"cargo built no executable for the test {package}:{test}")


def linked_libraries(binary):
    """The shared libraries `binary` loads, the dynamic loader among them."""
    listing = subprocess.run(["ldd", binary], capture_output=True, text=True, check=True).stdout
    libraries = []
    for line in listing.splitlines():
        found = re.search(r"(/\S+) \(0x", line)
        if found:
            libraries.append(found.group(1))
    return libraries


def copy_into(root, source, destination=None):
    """Copies `source` to the same absolute path under `root` (or `destination`)."""
    target = root + (destination or os.path.abspath(source))
    os.makedirs(os.path.dirname(target), exist_ok=True)
    if os.path.isdir(source):
        shutil.copytree(source, target, symlinks=False)
    else:
        shutil.copyfile(source, target)
        shutil.copymode(source, target)


def shell_quoted(word):
    return "'" + word.replace("'", "'\\''") + "'"


def write_init(root, test_arguments, environment):
    """The guest's only process: names its processor, runs the test, powers off."""
    arguments = " ".join(shell_quoted(argument) for argument in test_arguments)
    exports = "".join(f"export {shell_quoted(setting)}\n" for setting in ["SPPKIT_NO_SKIPS=1"] + environment)
    script = f"""#!/bin/busybox sh
/bin/busybox --install -s /bin
mount -t proc proc /proc
mount -t sysfs sys /sys
mount -t devtmpfs dev /dev
echo "{FEATURES_MARKER} $(grep -m1 '^flags' /proc/cpuinfo | cut -d: -f2)"
cd /tmp
{exports}/bin/test-under-emulation {arguments} 2>&1
status=$?
# A test killed by a signal: the kernel's record of where (an instruction's address).
dmesg | grep -E 'traps:|segfault' | sed 's/^/kernel: /'
echo "{EXIT_MARKER} $status"
# The console drains to the serial port after the write returns.
sleep 2
poweroff -f
"""
    with open(os.path.join(root, "init"), "w") as init:
        init.write(script)
    os.chmod(os.path.join(root, "init"), 0o755)


def build_boot_image(work, binary, manifest_dir, data, test_arguments, environment, cache):
    root = os.path.join(work, "root")
    for folder in ("bin", "proc", "sys", "dev", "tmp"):
        os.makedirs(os.path.join(root, folder))
    copy_into(root, BUSYBOX, "/bin/busybox")
    stripped = os.path.join(work, "test-under-emulation")
    # Debug information is most of a test binary and the guest does not need it.
    subprocess.run(["objcopy", "--strip-debug", binary, stripped], check=True)
    copy_into(root, stripped, "/bin/test-under-emulation")
    for library in linked_libraries(binary):
        copy_into(root, os.path.realpath(library), library)
    # Tests find their files relative to their package's folder, which must exist.
    os.makedirs(root + manifest_dir, exist_ok=True)
    for path in data:
        copy_into(root, os.path.join(REPO, path))
    write_init(root, test_arguments, environment)

    iso = os.path.join(work, "iso")
    os.makedirs(os.path.join(iso, "isolinux"))
    files = subprocess.run(["find", "."], cwd=root, capture_output=True, check=True).stdout
    with open(os.path.join(iso, "initrd"), "wb") as initrd:
        subprocess.run(["cpio", "--quiet", "-o", "-H", "newc"], cwd=root, input=files, stdout=initrd, check=True)
    shutil.copyfile(os.path.join(cache, KERNEL_NAME), os.path.join(iso, KERNEL_NAME))
    shutil.copyfile(ISOLINUX, os.path.join(iso, "isolinux", "isolinux.bin"))
    shutil.copyfile(LDLINUX, os.path.join(iso, "isolinux", "ldlinux.c32"))
    with open(os.path.join(iso, "isolinux", "isolinux.cfg"), "w") as config:
        config.write(f"DEFAULT linux\nPROMPT 0\nLABEL linux\n  KERNEL /{KERNEL_NAME}\n  INITRD /initrd\n"
                     f"  APPEND {KERNEL_ARGUMENTS}\n")
    image = os.path.join(work, "boot.iso")
    subprocess.run(["xorriso", "-as", "mkisofs", "-quiet", "-o", image, "-b", "isolinux/isolinux.bin",
                    "-c", "isolinux/boot.cat", "-no-emul-boot", "-boot-load-size", "4", "-boot-info-table", iso],
                   check=True, stderr=subprocess.DEVNULL)
    return image


def boot(work, image, timeout, cache):
    """Boots the emulated Skylake-X from `image`; returns what its serial port printed."""
    serial = os.path.join(work, "serial.txt")
    config = os.path.join(work, "bochsrc")
    with open(config, "w") as settings:
        settings.write(f"""memory: guest=1024, host=1024
cpu: model=corei7_skylake_x, count=1, ips=200000000
romimage: file={BIOS}
vgaromimage: file={VGA_BIOS}
ata0-master: type=cdrom, path={image}, status=inserted
boot: cdrom
com1: enabled=1, mode=file, dev={serial}
display_library: nogui
clock: sync=none, time0=local
log: {os.path.join(work, "bochs.log")}
panic: action=fatal
error: action=report
info: action=ignore
debug: action=ignore
""")
    try:
        subprocess.run([os.path.join(cache, BOCHS_NAME), "-q", "-f", config], stdin=subprocess.DEVNULL,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=timeout)
    except subprocess.TimeoutExpired:
        pass
    if not os.path.exists(serial):
        return ""
    with open(serial, errors="replace") as output:
        return output.read()


def run_test(args):
    if host_has_avx512():
        binary, manifest_dir = build_test(args.package, args.test, args.profile)
        return run_natively(args, binary, manifest_dir)
    missing = missing_prerequisites(args.cache)
    if missing:
        skip("the AVX-512 lockstep's bits under emulation need " + ", ".join(missing))
        return 0
    binary, manifest_dir = build_test(args.package, args.test, args.profile)
    work = tempfile.mkdtemp(prefix="sppkit-avx512-")
    try:
        return run_in_emulator(args, work, binary, manifest_dir)
    finally:
        if args.keep:
            print(f"the boot image and Bochs's log are in {work}")
        else:
            shutil.rmtree(work)


def run_natively(args, binary, manifest_dir):
    """Runs the test on this processor, which has AVX-512, as `cargo test` would."""
    print(f"this processor has AVX-512: {args.package}:{args.test} ({args.profile} profile) runs on it natively")
    environment = dict(os.environ, SPPKIT_NO_SKIPS="1")
    environment.update(setting.split("=", 1) for setting in args.env)
    return subprocess.run([binary] + args.test_args, cwd=manifest_dir, env=environment).returncode


def run_in_emulator(args, work, binary, manifest_dir):
    """Boots the test on the emulated processor and returns its exit status."""
    # --nocapture: a panic reaches the console at once, before any crash.
    test_arguments = ["--test-threads=1", "--nocapture"] + args.test_args
    image = build_boot_image(work, binary, manifest_dir, args.data, test_arguments, args.env, args.cache)
    started = time.monotonic()
    output = boot(work, image, args.timeout, args.cache)
    seconds = time.monotonic() - started
    features = re.search(re.escape(FEATURES_MARKER) + r"(.*)", output)
    if features is None:
        tail = "\n".join(output.splitlines()[-40:])
        sys.exit(f"the emulated machine did not reach the test within {args.timeout} s; its console:\n{tail}")
    lacking = [name for name in GUEST_NEEDS if name not in features.group(1).split()]
    if lacking:
        sys.exit(f"the emulated processor lacks {', '.join(lacking)}; its flags:{features.group(1)}")
    test_output = output[features.end():]
    exit_status = re.search(re.escape(EXIT_MARKER) + r" (\d+)", test_output)
    # The test's own "finished in" is the emulated clock's, not this machine's.
    print(f"{args.package}:{args.test} on Bochs's Skylake-X (AVX-512 F, BW, DQ, VL), {seconds:.0f} s to boot and run:")
    print(test_output[:exit_status.start()] if exit_status else test_output)
    if exit_status is None:
        sys.exit(f"the test's exit status did not reach the console within {args.timeout} s")
    return int(exit_status.group(1))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cache", default=DEFAULT_CACHE, help="where `fetch` puts the kernel (default: %(default)s)")
    commands = parser.add_subparsers(dest="command", required=True)
    commands.add_parser("fetch", help="download Debian's kernel into the cache")
    test = commands.add_parser("test", help="run an integration test on the emulated processor")
    test.add_argument("package", help="the workspace package, e.g. render")
    test.add_argument("test", help="the integration test's name, e.g. lockstep")
    test.add_argument("--with", dest="data", action="append", default=[],
                      help="a file or folder of the repository the test reads (repeatable)")
    test.add_argument("--env", action="append", default=[], metavar="NAME=VALUE",
                      help="an environment variable for the test (repeatable); SPPKIT_NO_SKIPS=1 is always set")
    test.add_argument("--profile", default="test", help="Cargo's profile for the test (default: %(default)s)")
    test.add_argument("--keep", action="store_true", help="keep the work folder (boot image, Bochs's log)")
    test.add_argument("--timeout", type=int, default=1500, help="seconds the emulated machine may run")
    test.add_argument("test_args", nargs="*", help="arguments to the test binary, after --")
    args = parser.parse_args()
    if args.command == "fetch":
        fetch(args.cache)
        return 0
    for path in args.data:
        if not os.path.exists(os.path.join(REPO, path)):
            parser.error(f"--with {path}: no such file or folder in {REPO}")
    for setting in args.env:
        if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=.*", setting):
            parser.error(f"--env {setting}: not NAME=VALUE")
    return run_test(args)


if __name__ == "__main__":
    sys.exit(main())
