"""Where and in what precision the torch networks run (``--device``, ``--precision``).

``device`` (every torch plugin's ``Config`` inherits :class:`DeviceOption`): ``auto`` picks CUDA when
present, else the CPU. ``precision`` (the matchers, :class:`RuntimeOptions`): ``fp32`` is the reference;
``bf16`` runs the parts of a network that have bfloat16 kernels in bfloat16 (linear layers,
attention) and keeps the rest (confidences, assignment, the scores returned) in float32; ``auto`` is
``bf16`` where the plugin measured it safe for its answers *and* the device computes bfloat16
natively (CUDA with bf16 support; a CPU with AVX512-BF16 or AMX-BF16 that torch and oneDNN may use), else
``fp32``; ``bf16`` asked for on a CPU without them runs emulated, slower than fp32, and the run says so
(:func:`bf16_emulated_because`). Of the extractors only
SuperPoint takes ``precision`` (its bf16 features are cached apart); the others stay float32 under every
precision: in bfloat16 ALIKED's keypoints moved (a third by more than 1 px) and it was no faster
(``docs/matching.md``).
"""

from __future__ import annotations

import contextlib
import functools
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import torch

from vpr_mcap.choices import Device, Precision
from vpr_mcap.config import check, choose, setting
from vpr_mcap.registry import Configured


def check_device(device: object) -> None:
    """A ValueError naming the choices unless ``device`` is a :class:`Device` or one device of a kind
    (``cuda:1``); the machine is not asked."""
    if not (isinstance(device, str) and re.fullmatch(r"auto|(cpu|cuda)(:\d+)?", device)):
        choose(Device, device)  # the message every choice has


@dataclass
class DeviceOption:
    """Where a torch plugin runs."""

    device: str = setting("auto", check=check_device)  # auto | cpu | cuda (or cuda:N)

    def __post_init__(self) -> None:
        check(self)  # every option of a torch plugin's Config (which inherits this) checked where it is made


@dataclass
class RuntimeOptions(DeviceOption):
    """Where a torch matcher runs and the precision it computes in."""

    precision: str = setting("fp32", check=lambda v: check_precision(v))  # fp32 | bf16 | auto


def check_precision(precision: object) -> None:
    """A ValueError naming the choices unless ``precision`` is a :class:`Precision`."""
    choose(Precision, precision)


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA if available, else CPU; ``cuda`` without a GPU is a one-line ValueError."""
    check_device(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {name!r} asked for, but torch sees no CUDA GPU here (use --device cpu or auto)")
    return device


BF16_CPU_FLAGS = ("avx512_bf16", "amx_bf16")  # /proc/cpuinfo's names of the instructions that compute bf16


def cpu_flags() -> set[str]:
    """The CPU's instruction-set flags: torch's own list where it has one, else ``/proc/cpuinfo`` (Linux)."""
    capabilities = getattr(torch.cpu, "get_capabilities", None)  # torch >= 2.7
    if capabilities is not None:
        return {name for name, present in capabilities().items() if present is True}
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return set(line.partition(":")[2].split())
    return set()


@functools.cache
def bf16_emulated_because(device_type: str = "cpu") -> str:
    """Why ``device_type`` computes bfloat16 by emulation (through float32, slower than float32 itself), or ``""``
    where it computes it natively. A CPU needs AVX512-BF16 or AMX-BF16 *and* torch's and oneDNN's kernels allowed
    to use them: ``ATEN_CPU_CAPABILITY`` and ``ONEDNN_MAX_CPU_ISA`` cap them below the hardware (how
    ``tests/cpu_emulation.py`` makes this machine compute as an AVX2 one), and then bf16 is emulated too."""
    if device_type == "cuda":
        return "" if torch.cuda.is_bf16_supported() else "this GPU has no bfloat16 arithmetic"
    if not cpu_flags() & set(BF16_CPU_FLAGS):
        return "this CPU has neither AVX512-BF16 nor AMX-BF16"
    capability = torch.backends.cpu.get_cpu_capability()
    if not capability.startswith("AVX512"):
        return f"torch's CPU kernels are capped at {capability} by ATEN_CPU_CAPABILITY"
    if not torch.ops.mkldnn._is_mkldnn_bf16_supported():
        return "oneDNN is kept from the CPU's bf16 instructions by ONEDNN_MAX_CPU_ISA"
    return ""


def native_bf16(device: torch.device) -> bool:
    """True when ``device`` computes bfloat16 in hardware (not emulated through float32)."""
    return not bf16_emulated_because(device.type)


def precision_line(plugin: object) -> str:
    """What a run says about a plugin's precision: ``""`` unless it computes bfloat16 by emulation (its ``device``
    and ``dtype``, :class:`TorchPlugin`), then one line saying so and that fp32 is faster there."""
    device, dtype = getattr(plugin, "device", None), getattr(plugin, "dtype", None)
    if not isinstance(device, torch.device) or dtype != torch.bfloat16 or native_bf16(device):
        return ""
    return (f"precision: bf16 on {device.type} is emulated ({bf16_emulated_because(device.type)}): much slower than "
            f"fp32 (18-69x measured, docs/matching.md); --precision fp32 or auto is faster here and the reference")


def placement(options: RuntimeOptions, safe_in_bf16: bool) -> tuple[torch.device, torch.dtype]:
    """Where a torch plugin runs and the dtype it computes in, from its ``device`` and ``precision`` options."""
    device = resolve_device(options.device)
    return device, compute_dtype(options.precision, device, safe_in_bf16)


class TorchPlugin(Configured):
    """Base of a torch plugin whose ``Config`` holds :class:`RuntimeOptions`: ``self.config`` (checked), then
    ``self.device`` and ``self.dtype`` (:func:`placement`); ``SAFE_IN_BF16``: precision ``auto`` may choose
    bfloat16, set only where that was measured to keep the plugin's answers (``docs/benchmarks.md``)."""

    SAFE_IN_BF16: ClassVar[bool] = False

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.device, self.dtype = placement(self.config, self.SAFE_IN_BF16)


def compute_dtype(precision: str, device: torch.device, safe_in_bf16: bool) -> torch.dtype:
    """The dtype a plugin computes in: ``auto`` gives bfloat16 only where ``safe_in_bf16`` and native."""
    choose(Precision, precision)
    if precision == "bf16" or (precision == "auto" and safe_in_bf16 and native_bf16(device)):
        return torch.bfloat16
    return torch.float32


@contextlib.contextmanager
def autocast(device: torch.device, dtype: torch.dtype) -> Iterator[None]:
    """Autocast to ``dtype`` on ``device``; a no-op for float32."""
    with torch.autocast(device.type, dtype=dtype, enabled=dtype != torch.float32):
        yield
