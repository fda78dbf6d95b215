"""The paper's networks in torch (this tree's code) against OpenVINO, a runtime made for Intel CPUs, side by side.

    pip install openvino
    python -m bench.runtime [--threads 1,2] [--repeat 3] [--keypoints 4096] [--size 1280x800]

Whether a second runtime would earn its place beside torch (issue 17): the dense part of SuperPoint (shared
encoder, both heads' convolutions, the descriptors' L2 normalisation) on one 1280x800 image, and SuperGlue's
GNN (18 layers) on two sets of 4096 keypoints, with random weights, at each thread count in fp32 and bf16.
OpenVINO runs the same modules: the GNN converted as it is, SuperPoint as the same weights in plain NCHW
operations (this tree's encoder keeps oneDNN's blocked tensors, which the converter does not take).

Each row: the best of ``--repeat`` calls after one warm-up, in a process with the commands' memory
settings; OpenVINO's conversion and compilation once ("ready in"); the largest difference of each output
from torch's fp32 (the descriptors are unit vectors; the GNN's outputs are of order 10). Prints markdown
with the load average it saw; compare rows of one run.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable

import torch
import torch.nn.functional as F

from vpr_mcap.matching.extractors.superpoint import SuperPoint
from vpr_mcap.memory import tune_for_batch_job

from .paper import load_average, markdown
from .timing import best_seconds


class PlainSuperPoint(torch.nn.Module):
    """SuperPoint's dense part in NCHW float32 operations, on a :class:`SuperPoint`'s own weights: the
    full-resolution heatmap and the normalised dense descriptors, as its ``heatmap`` and ``dense_descriptors``."""

    def __init__(self, net: SuperPoint) -> None:
        super().__init__()
        self.net = net

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = image
        for i, name in enumerate(self.net._encoder_names):  # pooled after the 2nd, 4th and 6th, as encode()
            x = F.relu(getattr(self.net, name)(x))
            if i in (1, 3, 5):
                x = F.max_pool2d(x, 2, 2)
        prob = F.softmax(self.net.convPb(F.relu(self.net.convPa(x))), dim=1)[:, :64]
        return F.pixel_shuffle(prob, 8)[:, 0], F.normalize(self.net.convDb(F.relu(self.net.convDa(x))), p=2, dim=1)


def torch_superpoint(dtype: torch.dtype) -> tuple[Callable, torch.nn.Module]:
    """This tree's SuperPoint (random weights, seed 0) as a call image -> (heatmap, descriptors) in ``dtype``."""
    torch.manual_seed(0)
    net = SuperPoint(dtype=dtype).eval()

    def dense(image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = net.encode(image)
        return net.heatmap(x), net.dense_descriptors(x)
    return dense, net


def torch_gnn(dtype: torch.dtype) -> tuple[Callable, torch.nn.Module]:
    """This tree's SuperGlue GNN (random weights, seed 0) as a call (d0, d1) -> (d0', d1'), autocast to ``dtype``."""
    from vpr_mcap.matching.matchers.superglue import SuperGlue
    from vpr_mcap.matching.runtime import autocast

    torch.manual_seed(0)
    gnn = SuperGlue().eval().gnn

    def run(d0: torch.Tensor, d1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        with autocast(d0.device, dtype):
            a, b = gnn(d0, d1)
        return a.float(), b.float()
    return run, gnn


def largest_difference(a: tuple, b: tuple) -> float:
    """The largest absolute difference between corresponding outputs."""
    pairs = zip(a, b, strict=True)
    return max(float((torch.as_tensor(x).float() - torch.as_tensor(y).float()).abs().max()) for x, y in pairs)


def rows_for(network: str, inputs: tuple[torch.Tensor, ...], threads: int, repeat: int, ov) -> list[list[str]]:
    """torch fp32 / bf16 and OpenVINO f32 / bf16 of one network at ``threads``."""
    torch.set_num_threads(threads)
    make = torch_superpoint if network == "superpoint" else torch_gnn
    out: list[list[str]] = []
    with torch.inference_mode():
        fp32, module = make(torch.float32)
        reference = fp32(*inputs)
        torch_s = {}
        for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16)):
            call = fp32 if dtype == torch.float32 else make(dtype)[0]
            diff = largest_difference(call(*inputs), reference)
            torch_s[name] = best_seconds(lambda call=call: call(*inputs), repeat)
            out.append([network, str(threads), f"torch {name}", f"{torch_s[name]:.3f}", "1.00x", "", f"{diff:.1e}"])
    source = PlainSuperPoint(module).eval() if isinstance(module, SuperPoint) else module
    start = time.perf_counter()
    with torch.no_grad():
        converted = ov.convert_model(source, example_input=inputs)
    converted_s = time.perf_counter() - start
    core = ov.Core()
    arrays = [x.numpy() for x in inputs]
    for hint, base in (("f32", "fp32"), ("bf16", "bf16")):
        start = time.perf_counter()
        request = core.compile_model(converted, "CPU", {"INFERENCE_NUM_THREADS": threads, "NUM_STREAMS": 1,
                                                        "INFERENCE_PRECISION_HINT": hint}).create_infer_request()
        ready_s = converted_s + time.perf_counter() - start
        result = request.infer(arrays)
        diff = largest_difference(tuple(result[i] for i in range(len(reference))), reference)
        seconds = best_seconds(lambda request=request: request.infer(arrays), repeat)
        out.append([network, str(threads), f"OpenVINO {hint}", f"{seconds:.3f}", f"{torch_s[base] / seconds:.2f}x",
                    f"{ready_s:.1f}", f"{diff:.1e}"])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.runtime", description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--threads", default=f"1,{os.cpu_count() or 1}", help="thread counts, comma-separated")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keypoints", type=int, default=4096)
    ap.add_argument("--size", default="1280x800", help="SuperPoint's input, WxH")
    args = ap.parse_args(argv)
    tune_for_batch_job()  # the allocator settings of a command: a fresh 1280x800 map is not faulted in anew each call
    try:
        import openvino as ov  # pyright: ignore[reportMissingImports]  # not a dependency: this benchmark's question
    except ImportError:
        print("error: bench.runtime compares against OpenVINO, which is not installed (pip install openvino)",
              file=sys.stderr)
        return 2
    width, height = (int(v) for v in args.size.split("x"))
    generator = torch.Generator().manual_seed(1)
    image = torch.rand(1, 1, height, width, generator=generator)
    descriptors = tuple(torch.randn(args.keypoints, 256, generator=generator) for _ in range(2))
    rows: list[list[str]] = []
    for threads in sorted({int(t) for t in args.threads.split(",")}):
        rows += rows_for("superpoint", (image,), threads, args.repeat, ov)
        rows += rows_for("gnn", descriptors, threads, args.repeat, ov)
    print(f"SuperPoint dense part on a {width}x{height} image; SuperGlue GNN on 2 x {args.keypoints} keypoints; "
          f"random weights; torch {torch.__version__}, OpenVINO {ov.__version__}; best of {args.repeat}; "
          f"load average {load_average()}.\n")
    print(markdown(["network", "threads", "runtime", "s", "speed vs torch (same precision)", "ready in s",
                    "max diff vs torch fp32"], rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
