"""Platform numerics pinned, so that the same command gives the same rows on every x86-64 machine.

The virtual clock makes an episode independent of the machine's speed, but not of its arithmetic:
OpenBLAS picks its kernels by CPU, numpy dispatches its SIMD loops by CPU (Intel's SVML on
AVX-512), MKL and ATen (torch) pick their own, and the kernels round differently. A pose that
differs in its last bit gives another IK, another plan, and in time another outcome. On one
machine, three short trials of the reference run (fixed (2, 1), blocks_3_6, trials 1, 2, 7)
changed in 451 of their 465 iteration rows (and one trial row) with OpenBLAS's Sandybridge
kernels instead of its Haswell ones, and in 418 with numpy's AVX2 loops switched off; glibc's
libm without FMA changed one grasp's physics (a grasp time) and no iteration row
(`python benchmarks/numerics.py --trials 1,2,7`).

`pin()` fixes every one of them to its AVX2 + FMA path, which Intel (since Haswell, 2013) and AMD
(since 2015) server CPUs have, through environment variables that the libraries read when they load: it must run
before numpy is imported, and importing dgbench runs it first. Worker processes inherit the
variables. Variables already set are left alone (`check()` then names them). glibc picks its
libm by CPU too (FMA or not), read before Python starts, so it is not pinned: every machine with
FMA takes the same one. The versions of the libraries matter as much; `constraints.txt` pins them
and `fingerprint()` records them and glibc's in every run, so that trials of different numerics
are never resumed into one run.
"""

from __future__ import annotations

import os
import platform
import sys
from importlib import metadata

BLAS_CORE = "Haswell"  # OpenBLAS's AVX2 + FMA kernels
PINNED = {
    "OPENBLAS_CORETYPE": BLAS_CORE,
    # numpy >= 2.4 names its AVX-512 dispatch targets so; the AVX2 target (X86_V3) stays on
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    "MKL_CBWR": "AVX2",  # MKL's conditional numerical reproducibility, AVX2 code path
    "ATEN_CPU_CAPABILITY": "avx2",  # torch's own kernels
}
# What decides an episode's numbers beyond dgbench's own code.
LIBRARIES = ("numpy", "scipy", "pybullet", "ompl", "numba", "llvmlite", "torch")


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


def pinnable() -> bool:
    """Whether this machine can take the pinned paths (x86-64 with AVX2 and FMA)."""
    return platform.machine() in ("x86_64", "AMD64") and {"avx2", "fma"} <= _cpu_flags()


def pin() -> None:
    """Sets the pinned variables that are not set yet (a no-op off x86-64 with AVX2 + FMA, where
    forcing the Haswell kernels would stop the process with an illegal instruction)."""
    if pinnable():
        for key, value in PINNED.items():
            os.environ.setdefault(key, value)


def blas_core() -> str:
    """The kernels numpy's BLAS runs ("?" when threadpoolctl cannot tell)."""
    try:
        import numpy  # noqa: F401  (threadpoolctl sees loaded libraries only)
        import threadpoolctl

        cores = {i.get("architecture") or "?" for i in threadpoolctl.threadpool_info() if i.get("user_api") == "blas"}
    except Exception:  # an unknown BLAS, or threadpoolctl missing: say so, never fail a run for it
        return "?"
    return ",".join(sorted(cores)) or "?"


def check() -> list[str]:
    """What keeps this process from the pinned numerics, one sentence each (empty when pinned)."""
    if not pinnable():
        return [f"this machine ({platform.machine()}) lacks x86-64 AVX2 + FMA, so rows may differ in their "
                "last bits from the pinned platform's, and in time in their outcomes"]
    problems = [f"{k}={os.environ.get(k)!r} (pinned: {v!r})" for k, v in PINNED.items() if os.environ.get(k) != v]
    if "numpy" in sys.modules:  # loaded before pin() ran: the variables came too late
        core = blas_core()
        if core != BLAS_CORE:
            problems.append(f"OpenBLAS runs its {core} kernels, not {BLAS_CORE} (numpy was loaded before "
                            "dgbench set OPENBLAS_CORETYPE: import dgbench first)")
        on = [t for t in PINNED["NPY_DISABLE_CPU_FEATURES"].split() if _numpy_features().get(t)]
        if on:
            problems.append(f"numpy dispatches to {' '.join(on)} (it was loaded before dgbench switched them off: "
                            "import dgbench first)")
    return problems


def _numpy_features() -> dict:
    try:
        from numpy._core._multiarray_umath import __cpu_features__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__
    return dict(__cpu_features__)


def fingerprint() -> str:
    """The numerics of this process: machine, BLAS kernels and library versions."""
    def version(name: str) -> str:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return "-"

    core = blas_core()  # loads numpy, so that check() sees what it runs
    pinned = "pinned" if pinnable() and not check() else "unpinned"
    libc = "-".join(platform.libc_ver()) or "libc-?"  # libm's sin, cos, exp move PyBullet's contacts too
    libs = " ".join(f"{n}-{version(n)}" for n in LIBRARIES)
    return f"{platform.machine()} {pinned} blas-{core} {libc} {libs}"


__all__ = ["BLAS_CORE", "PINNED", "blas_core", "check", "fingerprint", "pin", "pinnable"]
