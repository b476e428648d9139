"""Process-level XLA settings that must be in place before JAX creates its CPU backend."""

from __future__ import annotations

import os


def _cpu_has_avx512() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return " avx512f" in f.read()
    except OSError:
        return False


def configure_xla() -> None:
    """Prefer 512-bit vectors on AVX-512 CPUs (about +15 % on the simulator here).

    XLA's CPU backend defaults to 256-bit vectors. The flag only affects CPU code generation,
    so a GPU run is unchanged. Nothing is changed when the user already set the flag, or set
    AGILEPE_NO_XLA_TUNING=1.
    """
    if os.environ.get("AGILEPE_NO_XLA_TUNING") == "1":
        return
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_prefer_vector_width" not in flags and _cpu_has_avx512():
        os.environ["XLA_FLAGS"] = (flags + " --xla_cpu_prefer_vector_width=512").strip()
