"""The AVX2 emulation (tests/cpu_emulation.py) takes effect in every library it names, and under it ``--precision
auto`` computes in float32 while a forced bf16 says, in one line, that it is emulated.

CI runs the fast set a second time under the emulation (``.ci/run``); this is what makes that run an AVX2 one.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.cpu_emulation import avx2_environment, cpu_flags

ROOT = Path(__file__).resolve().parents[1]

# What the emulated process reports: each library's own view of the CPU it computes for.
_PROBE = r"""
import json, sys
import cv2, numpy, torch
from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__
from vpr_mcap.matching import FrameMatchingStage, MatchingConfig
from vpr_mcap.matching.runtime import bf16_emulated_because, compute_dtype
options = {"random_weights": True, "max_keypoints": 64}
stages = {p: FrameMatchingStage(MatchingConfig(matcher="superpoint-superglue", matcher_options=options, precision=p,
                                               detector="none")) for p in ("auto", "bf16")}
print(json.dumps({
    "torch": torch.backends.cpu.get_cpu_capability(),
    "onednn_bf16": bool(torch.ops.mkldnn._is_mkldnn_bf16_supported()),
    "numpy": [name for name in __cpu_dispatch__ if __cpu_features__.get(name)],
    "emulated_because": bf16_emulated_because("cpu"),
    "auto_even_where_safe": str(compute_dtype("auto", torch.device("cpu"), safe_in_bf16=True)),
    "runtime": {p: s.method.runtime() for p, s in stages.items()},
    "choices": {p: s.choices for p, s in stages.items()},
}))
"""


@pytest.fixture(scope="module")
def emulated() -> tuple[dict, str]:
    """The probe's report and its stderr, in a process under the emulation (whatever this one runs under)."""
    env = {k: v for k, v in os.environ.items() if k not in avx2_environment()} | avx2_environment()
    out = subprocess.run([sys.executable, "-c", _PROBE], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


def test_the_emulation_caps_torch_onednn_and_numpy_at_avx2(emulated):
    report, stderr = emulated
    assert report["torch"] in ("AVX2", "DEFAULT")  # DEFAULT: a CPU below AVX2
    assert not report["onednn_bf16"]
    assert not [name for name in report["numpy"] if name == "X86_V4" or name.startswith("AVX512")], report["numpy"]
    assert "OpenCV" not in stderr and "OPENCV" not in stderr  # it names only features this CPU has: no warning


def test_precision_auto_is_fp32_and_forced_bf16_says_it_is_emulated(emulated):
    report, _ = emulated
    assert report["emulated_because"]  # a reason, in words
    assert report["auto_even_where_safe"] == "torch.float32"  # even a plugin measured safe in bf16
    assert report["runtime"]["auto"]["matcher_precision"] == "fp32"
    assert report["runtime"]["bf16"]["matcher_dtype"] == "bfloat16"  # asked for: it runs, emulated
    said = [line for line in report["choices"]["bf16"] if line.startswith("precision:")]
    assert len(said) == 1 and "emulated" in said[0] and "slower than fp32" in said[0], said
    assert report["emulated_because"] in said[0]
    assert not [line for line in report["choices"]["auto"] if line.startswith("precision:")]


def test_opencv_is_told_only_the_features_the_cpu_has():
    family_23 = {"avx", "avx2", "fma", "f16c", "bmi2"}  # AMD EPYC family 23: no AVX-512, no AVX-VNNI
    assert "OPENCV_CPU_DISABLE" not in avx2_environment(family_23)
    icelake = family_23 | {"avx512f", "avx512cd", "avx512bw", "avx512dq", "avx512vl", "avx512_vnni"}
    disabled = avx2_environment(icelake)["OPENCV_CPU_DISABLE"].split(",")
    assert {"AVX512F", "AVX512-SKX", "AVX512-CLX", "AVX512VNNI"} <= set(disabled)
    assert "AVX512-ICL" not in disabled and "AVX_VNNI" not in disabled  # lacks vbmi2, bitalg, ...; avx_vnni
    if "avx512f" in cpu_flags():
        assert "AVX512F" in avx2_environment()["OPENCV_CPU_DISABLE"]
