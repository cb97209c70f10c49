"""Across machines: the same ``kobot-sim`` runs on two architectures, file by file.

    python benchmarks/bench_cross_arch.py run OUT [--duration-scale 1.0]
    python benchmarks/bench_cross_arch.py compare A B [--verbose]

``run`` writes, for each case (paper-static RLA, paper-dynamic LBA, real-6 BEECLUST), the
``kobot-sim --out`` folder of each kernel (``OUT/<case>/python``, and ``OUT/<case>/compiled``
when the compiled kernel is installed), checks that the two kernels wrote the same bytes
(all but ``run.yaml``, the provenance, and ``summary.json``'s ``wall_seconds`` and the kernel's
name, which are the machine's or the invocation's, not the run's), and
records the machine in ``OUT/machine.json`` (architecture, C library, Python, numpy, and
``GLIBC_TUNABLES``, which can switch glibc's FMA code paths off).  ``compare`` compares every
file of A with the same file of B: byte for byte, and where they differ, number by number
(how many numbers differ, and by how much).  Exit
status 0 when every file is identical, 1 when any differs, 2 for bad arguments.

``.ci/arm-leg`` runs ``run`` in its ARM root and on the host, then ``compare``
(docs/benchmarks.md, "Across machines").
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import struct
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: name: (scenario, method, simulated seconds); RLA and LBA learn, so their states and traces
#: carry the libm-dependent numbers (Q-values, LBA vectors), BEECLUST the collision geometry
CASES = {
    "paper-static-rla": ("paper-static", "rla", 20000.0),
    "paper-dynamic-lba": ("paper-dynamic", "lba", 20000.0),
    "real-6-beeclust": ("real-6", "beeclust", 7200.0),
}
SEED = 29
NUMBER = re.compile(rb"-?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")
#: what is the machine's or the invocation's and not the run's: summary.json's wall time and the
#: kernel's name in summary.json (also as the parameter sim.kernel) and scenario.yaml: the runs
#: record which kernel computed them
NOT_THE_RUN = re.compile(rb'\n *"wall_seconds": [^\n]*|\n *"(?:sim\.)?kernel": [^\n]*|\n *kernel: [^\n]*')
#: the run's provenance (the command line, the time, the git commit, the kernel): never the same
PROVENANCE = {"run.yaml"}


def kernel_installed() -> bool:
    try:
        import kobot_simkernel  # noqa: F401
    except ImportError:
        return False
    return True


def run(out: Path, scale: float) -> int:
    """The cases on each kernel into ``out``; 1 if the kernels disagree here."""
    import numpy

    kernels = ["python", *(["compiled"] if kernel_installed() else [])]
    if os.environ.get("KOBOT_REQUIRE_KERNEL") == "1" and len(kernels) == 1:
        raise SystemExit("bench_cross_arch: the compiled kernel is not installed (KOBOT_REQUIRE_KERNEL=1)")
    out.mkdir(parents=True, exist_ok=True)
    machine = {
        "machine": platform.machine(),
        "libc": " ".join(platform.libc_ver()),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "kernels": kernels,
        "GLIBC_TUNABLES": os.environ.get("GLIBC_TUNABLES", ""),
    }
    (out / "machine.json").write_text(json.dumps(machine, indent=2) + "\n")
    print(f"bench_cross_arch: {json.dumps(machine)}")
    status = 0
    for case, (scenario, method, duration) in CASES.items():
        for kernel in kernels:
            folder = out / case / kernel
            cmd = [sys.executable, "-m", "sim_hal.cli", "--scenario", scenario, "--method", method]
            cmd += ["--duration", f"{duration * scale:g}", "--seed", str(SEED), "--out", str(folder)]
            cmd += ["--set", f"sim.kernel={kernel}"]
            start = time.monotonic()
            done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
            if done.returncode != 0:
                raise SystemExit(f"bench_cross_arch: {' '.join(cmd)} failed: {done.stderr[-2000:]}")
            print(f"bench_cross_arch: {case} {kernel}: {time.monotonic() - start:.1f} s")
        if len(kernels) == 2:
            same = not differing(out / case / "python", out / case / "compiled")
            verdict = "the same" if same else "DIFFERENT"
            print(f"bench_cross_arch: {case}: the two kernels wrote {verdict} files")
            status |= 0 if same else 1
    return status


def files(folder: Path) -> list[Path]:
    return sorted(
        p.relative_to(folder) for p in folder.rglob("*") if p.is_file() and p.name not in PROVENANCE
    )


def content(path: Path) -> bytes:
    """A file's bytes, less what is not the run's (:data:`NOT_THE_RUN`)."""
    return NOT_THE_RUN.sub(b"", path.read_bytes())


def differing(a: Path, b: Path) -> list[Path]:
    """The files (relative paths) that are not byte-identical in ``a`` and ``b``, or missing in one."""
    names = sorted(set(files(a)) | set(files(b)))
    same = [n for n in names if (a / n).is_file() and (b / n).is_file() and content(a / n) == content(b / n)]
    return [n for n in names if n not in same]


def ulps(x: float, y: float) -> int:
    """How many doubles lie between x and y (0 when equal)."""

    def ordered(v: float) -> int:
        i = struct.unpack("<q", struct.pack("<d", v))[0]
        return i if i >= 0 else -(i & 0x7FFFFFFFFFFFFFFF)

    return abs(ordered(x) - ordered(y))


def number_diff(a: bytes, b: bytes) -> str:
    """How two texts differ: in their numbers only (how many, and by how much), or otherwise.

    Numbers printed in full (17 significant digits, as JSON writes a learning state) are
    compared in ulps; rounded ones (poses, NAS) only by their relative difference.
    """
    if NUMBER.sub(b"#", a) != NUMBER.sub(b"#", b):
        return "differs in more than its numbers"
    numbers = list(zip(NUMBER.findall(a), NUMBER.findall(b), strict=True))
    pairs = [(x, y) for x, y in numbers if x != y]
    rel = max(abs(float(x) - float(y)) / max(abs(float(x)), abs(float(y))) for x, y in pairs)
    full = [ulps(float(x), float(y)) for x, y in pairs if min(len(x), len(y)) >= 17]
    in_ulps = f", full-precision ones by up to {max(full)} ulp" if full else ""
    return f"{len(pairs)} of {len(numbers)} numbers differ, by up to {rel:.1e} relative{in_ulps}"


def compare(a: Path, b: Path, verbose: bool = False) -> int:
    for label, folder in (("A", a), ("B", b)):
        info = folder / "machine.json"
        if info.is_file():
            print(f"bench_cross_arch: {label} = {folder}: {json.dumps(json.loads(info.read_text()))}")
    names = [n for n in sorted(set(files(a)) | set(files(b))) if n.name != "machine.json"]
    bad = set(differing(a, b))
    for name in names:
        if name not in bad:
            if verbose:
                print(f"identical  {name}")
        elif (a / name).is_file() and (b / name).is_file():
            print(f"DIFFERENT  {name}: {number_diff(content(a / name), content(b / name))}")
        else:
            print(f"MISSING    {name} in {'B' if (a / name).is_file() else 'A'}")
    same = len([n for n in names if n not in bad])
    print(f"bench_cross_arch: {same} of {len(names)} files identical")
    return 0 if same == len(names) else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="the cases on each kernel, into OUT")
    r.add_argument("out", type=Path)
    r.add_argument("--duration-scale", type=float, default=1.0, help="scale every case's duration")
    c = sub.add_parser("compare", help="every file of A against B")
    c.add_argument("a", type=Path)
    c.add_argument("b", type=Path)
    c.add_argument("--verbose", action="store_true", help="name the identical files too")
    args = p.parse_args(argv)
    if args.command == "run":
        return run(args.out, args.duration_scale)
    for folder in (args.a, args.b):
        if not folder.is_dir():
            p.error(f"{folder} is not a folder")
    return compare(args.a, args.b, args.verbose)


if __name__ == "__main__":
    raise SystemExit(main())
