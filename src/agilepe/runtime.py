"""Process-level XLA settings that must be in place before JAX creates its CPU backend."""

from __future__ import annotations

import os
from importlib import metadata

TESTED_JAXLIB = "0.10."
"""The jaxlib series these flags were measured on; XLA aborts on flags it does not know."""


def _cpu_has_avx512() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return " avx512f" in f.read()
    except OSError:
        return False


def _jaxlib_version() -> str:
    try:
        return metadata.version("jaxlib")
    except metadata.PackageNotFoundError:
        return ""


def configure_xla() -> None:
    """CPU code-generation settings measured on the simulator and environment.

    - Reductions stay in XLA's own fused loops instead of YNNPACK library calls: our
      reductions run over 3 or 4 components, where a library call per reduction costs more
      than it saves (about +25 % on the environment step here). Matrix products keep YNNPACK.
    - 512-bit vectors on AVX-512 CPUs (XLA defaults to 256): about +15 % on the simulator.

    Both flags only affect CPU code generation, so a GPU run is unchanged. A flag the user
    already set is left alone; AGILEPE_NO_XLA_TUNING=1 turns all of this off, and nothing is
    set for an untested jaxlib series (XLA refuses to start on an unknown flag).
    """
    if os.environ.get("AGILEPE_NO_XLA_TUNING") == "1":
        return
    if not _jaxlib_version().startswith(TESTED_JAXLIB):
        return
    flags = os.environ.get("XLA_FLAGS", "")
    extra = []
    if "xla_cpu_experimental_ynn_fusion_type" not in flags:
        extra.append("--xla_cpu_experimental_ynn_fusion_type=-reduce")
    if "xla_cpu_prefer_vector_width" not in flags and _cpu_has_avx512():
        extra.append("--xla_cpu_prefer_vector_width=512")
    if extra:
        os.environ["XLA_FLAGS"] = " ".join([flags, *extra]).strip()
