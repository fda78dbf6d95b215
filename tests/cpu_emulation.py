"""The environment that makes the numeric libraries of this machine compute as on an AVX2-only x86-64 CPU.

An AVX2 machine (AMD EPYC family 23: AVX2 and FMA, no AVX-512, no bf16) takes other kernels than an AVX-512
one in every library that dispatches on the CPU, so float results differ in the last digits. Each library
has its own switch, and each is capped here:

- torch's own kernels: ``ATEN_CPU_CAPABILITY=avx2``; oneDNN (convolutions, bf16): ``ONEDNN_MAX_CPU_ISA=AVX2``
  (``DNNL_MAX_CPU_ISA``, its older name, too); MKL (torch's BLAS): ``MKL_ENABLE_INSTRUCTIONS=AVX2``;
- numpy's dispatched loops: ``NPY_DISABLE_CPU_FEATURES``, the dispatch targets above AVX2 (X86_V3) this
  machine has (``numpy.show_runtime()`` lists them under ``found``);
- OpenBLAS (numpy's, scipy's, OpenCV's): ``OPENBLAS_CORETYPE=Haswell``;
- OpenCV's dispatched code: ``OPENCV_CPU_DISABLE``, the AVX-512 (and AVX-VNNI) features this machine has.
  Only features present are named: OpenCV prints a warning at import for one the machine lacks.

``.ci/run`` runs the fast set a second time under it::

    eval "$(python -m tests.cpu_emulation)" && python -m pytest -q -m "not slow"
"""

from __future__ import annotations

import shlex
from pathlib import Path

# OpenCV's name of a feature -> the /proc/cpuinfo flags it needs (OpenCV's composite groups: all of them).
_AVX512_SKX = ("avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl")
_OPENCV_FEATURES: dict[str, tuple[str, ...]] = {
    "AVX512F": ("avx512f",), "AVX512CD": ("avx512cd",), "AVX512BW": ("avx512bw",), "AVX512DQ": ("avx512dq",),
    "AVX512VL": ("avx512vl",), "AVX512IFMA": ("avx512ifma",), "AVX512VBMI": ("avx512vbmi",),
    "AVX512VBMI2": ("avx512_vbmi2",), "AVX512VNNI": ("avx512_vnni",), "AVX512BITALG": ("avx512_bitalg",),
    "AVX512VPOPCNTDQ": ("avx512_vpopcntdq",), "AVX_VNNI": ("avx_vnni",),
    "AVX512-COMMON": ("avx512f", "avx512cd"), "AVX512-SKX": _AVX512_SKX,
    "AVX512-CLX": (*_AVX512_SKX, "avx512_vnni"), "AVX512-CNL": (*_AVX512_SKX, "avx512ifma", "avx512vbmi"),
    "AVX512-ICL": (*_AVX512_SKX, "avx512ifma", "avx512vbmi", "avx512_vnni", "avx512_vbmi2", "avx512_bitalg",
                   "avx512_vpopcntdq"),
}


def cpu_flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    """The flags of the first CPU in ``/proc/cpuinfo`` (empty where there is none: not Linux x86)."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.partition(":")[2].split())
    return set()


def numpy_features_above_avx2() -> list[str]:
    """numpy's dispatch targets above AVX2 that this machine runs (the ones to switch off): X86_V4 and the
    AVX512 groups (numpy 2.4 dispatches to X86_V3, X86_V4, AVX512_ICL, AVX512_SPR; older ones to AVX512F, ...)."""
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__  # numpy's private record

    return [name for name in __cpu_dispatch__
            if (name == "X86_V4" or name.startswith("AVX512")) and __cpu_features__.get(name)]


def avx2_environment(flags: set[str] | None = None) -> dict[str, str]:
    """The variables that cap every numeric library here at AVX2 (see the module's docstring)."""
    flags = cpu_flags() if flags is None else flags
    env = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "DNNL_MAX_CPU_ISA": "AVX2",
           "MKL_ENABLE_INSTRUCTIONS": "AVX2", "OPENBLAS_CORETYPE": "Haswell"}
    numpy_off = numpy_features_above_avx2()
    if numpy_off:
        env["NPY_DISABLE_CPU_FEATURES"] = " ".join(numpy_off)
    opencv_off = [name for name, needs in _OPENCV_FEATURES.items() if flags.issuperset(needs)]
    if opencv_off:
        env["OPENCV_CPU_DISABLE"] = ",".join(opencv_off)
    return env


def main() -> None:
    """Print the variables as shell ``export`` lines (``eval "$(python -m tests.cpu_emulation)"``)."""
    for name, value in avx2_environment().items():
        print(f"export {name}={shlex.quote(value)}")


if __name__ == "__main__":
    main()
