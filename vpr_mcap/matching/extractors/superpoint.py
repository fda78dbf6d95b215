"""SuperPoint (DeTone et al., CVPR-W 2018): keypoint detector and descriptor, written for this project.

Shared VGG-style encoder (8 conv layers, 3 max-pools: 1/8 resolution), a 65-channel detector head
(64 cells of an 8x8 block + "no keypoint" dustbin, softmax, depth-to-space) and a 256-d descriptor
head (bilinearly sampled at the keypoints, L2-normalised). Parameter names follow the authors'
``superpoint_v1.pth`` so that it loads with ``strict=True``. On a CPU the convolutions run on oneDNN
tensors (float32: the same bits as NCHW calls, faster; bfloat16 under ``precision``); NMS windows are
separable (exact). The network, then the extractor plugin around it (``superpoint``: weights lookup, gray
input, :class:`Features` out).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from vpr_mcap.config import check, setting
from vpr_mcap.matching.base import Features, options_key, to_gray_float
from vpr_mcap.matching.cores import lent_cores
from vpr_mcap.matching.runtime import autocast, native_bf16
from vpr_mcap.matching.weights import OfficialNetwork, OfficialOptions


@dataclass
class SuperPointConfig:
    nms_radius: int = setting(4, ge=0, le=64)  # px: the NMS window is 2r + 1
    keypoint_threshold: float = setting(0.005, ge=0, le=1)  # on the detector's probabilities (1: none passes)
    max_keypoints: int = setting(4096, ge=-1, le=1_000_000)  # the paper: four times the outdoor 1024; <= 0: all
    remove_borders: int = setting(4, ge=0, le=1024)  # px

    def __post_init__(self) -> None:
        check(self)  # a value given as an option (extractor_options, ...) is checked here, one line naming it


def sliding_max(x: torch.Tensor, radius: int, dim: int) -> torch.Tensor:
    """Maximum of x over [i - r, i + r] along ``dim`` (-1 or -2), beyond the edges nothing (-inf), as
    ``max_pool2d`` pads: windows of doubling width, then two overlapping ones cover 2r + 1 (log2 passes)."""
    k = 2 * radius + 1
    m = F.pad(x, (radius, radius) if dim == -1 else (0, 0, radius, radius), value=-math.inf)
    width = 1
    while 2 * width <= k:
        m = torch.maximum(m.narrow(dim, 0, m.shape[dim] - width), m.narrow(dim, width, m.shape[dim] - width))
        width *= 2
    if width < k:
        rest = k - width
        m = torch.maximum(m.narrow(dim, 0, m.shape[dim] - rest), m.narrow(dim, rest, m.shape[dim] - rest))
    return m


def window_max(x: torch.Tensor, radius: int) -> torch.Tensor:
    """Maximum over each (2r+1)^2 window of (B,H,W) (padding never wins), as one row pass then one column pass:
    the same values as a square max-pool (a maximum is exact), 4x faster at r = 4."""
    return sliding_max(sliding_max(x, radius, -1), radius, -2)


def max_pool_2x2(x: torch.Tensor) -> torch.Tensor:
    """2x2 max-pooling, stride 2, of (B,C,H,W): ``max_pool2d`` on oneDNN tensors (its own fast kernel), else the
    maximum of the even and odd rows, then of the even and odd columns (the same values; 3x faster than
    ``max_pool2d`` on a NCHW CPU tensor, which also computes the arg-max indices)."""
    if x.is_mkldnn or x.device.type != "cpu":
        return F.max_pool2d(x, 2, 2)
    h, w = x.shape[-2] // 2 * 2, x.shape[-1] // 2 * 2
    rows = torch.maximum(x[..., 0:h:2, :w], x[..., 1:h:2, :w])
    return torch.maximum(rows[..., 0::2], rows[..., 1::2])


def conv_relu(conv: nn.Conv2d, x: torch.Tensor) -> torch.Tensor:
    """ReLU(conv(x)) in place; on a oneDNN tensor by oneDNN directly, in the tensor's dtype."""
    if not x.is_mkldnn:
        return F.relu_(conv(x))
    assert conv.bias is not None and not isinstance(conv.padding, str)  # SuperPoint's convolutions: bias, int padding
    weight, bias = conv.weight.to(x.dtype), conv.bias.to(x.dtype)
    return torch.relu_(torch.mkldnn_convolution(x, weight, bias, conv.padding, conv.stride, conv.dilation, conv.groups))


def dense_float(x: torch.Tensor) -> torch.Tensor:
    """A dense float32 tensor of a oneDNN or dense one of any dtype."""
    return (x.to_dense() if x.is_mkldnn else x).float()


def onednn_layout(image: torch.Tensor, dtype: torch.dtype) -> bool:
    """Whether the convolutions run on oneDNN tensors: on a CPU with oneDNN, for float32 or native bfloat16."""
    return (image.device.type == "cpu" and torch.backends.mkldnn.is_available()
            and (dtype == torch.float32 or (dtype == torch.bfloat16 and native_bf16(image.device))))


def nms(scores: torch.Tensor, radius: int) -> torch.Tensor:
    """Keep (B,H,W) scores that are the maximum of their (2r+1)^2 window, zero the rest.

    Two rounds let points that were only suppressed by a suppressed neighbour come back.
    """
    keep = scores == window_max(scores, radius)
    for _ in range(2):
        covered = window_max(keep.float(), radius) > 0
        rest = torch.where(covered, torch.zeros_like(scores), scores)
        keep = keep | ((rest == window_max(rest, radius)) & ~covered)
    return torch.where(keep, scores, torch.zeros_like(scores))


def sample_descriptors(keypoints: torch.Tensor, dense: torch.Tensor, cell: int = 8) -> torch.Tensor:
    """Bilinearly sample (1,D,h,w) descriptors at (N,2) pixel xy; returns (N,D), unit norm.

    The authors' mapping, which the released weights were trained with: pixel ``cell/2 - 0.5``
    lands on the first cell centre and pixel ``w*cell - 1`` (the last column) on the last one,
    linearly between (``align_corners=True``). It is not ``8 i + 3.5`` at cell i: the grid is
    stretched by ``8 (w - 1) / (8 w - 4.5)``, which moves a sample by up to 0.44 of a cell at the far edge.
    """
    _, _, h, w = dense.shape
    first = cell / 2 - 0.5
    span = keypoints.new_tensor([w * cell - 1 - first, h * cell - 1 - first])
    grid = ((keypoints - first) / span * 2 - 1).view(1, 1, -1, 2)
    desc = F.grid_sample(dense, grid, mode="bilinear", align_corners=True)
    return F.normalize(desc.view(dense.shape[1], -1).t(), p=2, dim=1)


def inside_border(rows: torch.Tensor, cols: torch.Tensor, border: int, height: int, width: int) -> torch.Tensor:
    """Mask of pixels at least ``border`` pixels from every edge of a (height, width) map."""
    return (rows >= border) & (rows < height - border) & (cols >= border) & (cols < width - border)


def select_keypoints(heat: torch.Tensor, config: SuperPointConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """NMS, threshold, border removal, top-k on a (H,W) heatmap -> (N,2) xy float, (N,) scores.

    The authors' order of steps, which fixes which keypoints survive and in what order: the
    thresholded maxima in row-major order, those near the border dropped, then (if more than
    ``max_keypoints``) ``torch.topk`` of that list, so ties at the cut fall as ``torch.topk`` breaks
    them and the kept keypoints come in descending score; without a cut they stay row-major.
    """
    heat = nms(heat[None], config.nms_radius)[0]
    rows, cols = torch.nonzero(heat > config.keypoint_threshold, as_tuple=True)
    keep = inside_border(rows, cols, config.remove_borders, *heat.shape)
    rows, cols = rows[keep], cols[keep]
    scores = heat[rows, cols]
    if 0 < config.max_keypoints < len(scores):
        scores, top = torch.topk(scores, config.max_keypoints, dim=0)
        rows, cols = rows[top], cols[top]
    return torch.stack([cols, rows], 1).float(), scores


class SuperPoint(nn.Module):
    """Image (1,1,H,W) gray in [0,1] -> keypoints (N,2) xy, scores (N,), descriptors (N,256)."""

    def __init__(self, config: SuperPointConfig | None = None, dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        self.config = config or SuperPointConfig()
        self.dtype = dtype  # of the convolutions; softmax, normalisation and keypoint selection are float32
        widths = [(1, 64), (64, 64), (64, 64), (64, 64), (64, 128), (128, 128), (128, 128), (128, 128)]
        names = ["conv1a", "conv1b", "conv2a", "conv2b", "conv3a", "conv3b", "conv4a", "conv4b"]
        for name, (cin, cout) in zip(names, widths, strict=True):
            setattr(self, name, nn.Conv2d(cin, cout, 3, padding=1))
        self._encoder_names = names
        self.convPa = nn.Conv2d(128, 256, 3, padding=1)
        self.convPb = nn.Conv2d(256, 65, 1)
        self.convDa = nn.Conv2d(128, 256, 3, padding=1)
        self.convDb = nn.Conv2d(256, 256, 1)

    def encode(self, image: torch.Tensor) -> torch.Tensor:
        """Shared encoder: (B,1,H,W) -> (B,128,H/8,W/8).

        On a CPU the maps stay in oneDNN's blocked layout from the first convolution to the heads' first:
        the convolutions a NCHW float32 call runs, without the reorders to and from NCHW around each of
        them (same bits, 1.5x faster at 1280x960) and with oneDNN's own pooling; bfloat16 the same way.
        """
        x = image  # elsewhere (CUDA, a CPU without oneDNN or native bfloat16) the forward pass's autocast rules
        if onednn_layout(image, self.dtype):
            x = image.to_mkldnn(self.dtype) if self.dtype != torch.float32 else image.to_mkldnn()
        for i, name in enumerate(self._encoder_names):
            with lent_cores():  # oneDNN's convolutions: the same bits at any thread count
                x = conv_relu(getattr(self, name), x)  # in place: a full-resolution map is 315 MB at 1280x960
            if i in (1, 3, 5):
                x = max_pool_2x2(x)
        return x

    def heatmap(self, x: torch.Tensor) -> torch.Tensor:
        """Detector head: softmax over 65 channels, drop the dustbin, depth-to-space -> (B,H,W), float32.

        The 1x1 convolution runs in float32 on the dense map (in float32 the path and bits of a NCHW call)."""
        with lent_cores():  # oneDNN's convolution: the same bits at any thread count (the 1x1 after it is not)
            hidden = conv_relu(self.convPa, x)
        with torch.autocast(hidden.device.type, enabled=False):  # float32 on every path
            logits = self.convPb(dense_float(hidden))
        prob = F.softmax(logits, dim=1)[:, :64]
        return F.pixel_shuffle(prob, 8)[:, 0]

    def dense_descriptors(self, x: torch.Tensor) -> torch.Tensor:
        """Descriptor head: (B,256,H/8,W/8), L2-normalised along channels, float32."""
        with lent_cores():  # as in the detector head
            hidden = conv_relu(self.convDa, x)
        with torch.autocast(hidden.device.type, enabled=False):
            return F.normalize(self.convDb(dense_float(hidden)), p=2, dim=1)

    @torch.no_grad()
    def forward(self, image: torch.Tensor) -> dict[str, torch.Tensor]:
        """One image (1,1,H,W) -> dict(keypoints, scores, descriptors); H and W should be multiples of 8."""
        with autocast(image.device, self.dtype if not onednn_layout(image, self.dtype) else torch.float32):
            x = self.encode(image)
            heat = self.heatmap(x)[0]
            dense = self.dense_descriptors(x)
        keypoints, scores = select_keypoints(heat, self.config)
        descriptors = sample_descriptors(keypoints, dense)
        return {"keypoints": keypoints, "scores": scores, "descriptors": descriptors}


# ------------------------------------------------------------------------------------- the extractor plugin


@dataclass
class SuperPointExtractorConfig(SuperPointConfig, OfficialOptions):
    """The network's options plus where its official weights come from, where it runs and in what precision."""


class SuperPointExtractor(OfficialNetwork):
    """SuperPoint keypoints and descriptors with the authors' ``superpoint_v1.pth`` (loaded strictly)."""

    name = "superpoint"
    version = "2"  # 2: the authors' descriptor sampling and uint8 gray input (features changed)
    Config = SuperPointExtractorConfig
    Network, NetworkConfig, WEIGHTS_FILE = SuperPoint, SuperPointConfig, "superpoint_v1.pth"
    config: SuperPointExtractorConfig
    network_config: SuperPointConfig
    # Not measured safe, so precision "auto" keeps float32 (docs/benchmarks.md, "Paper setting"); bf16 is for who asks.
    SAFE_IN_BF16 = False

    def config_key(self) -> str:
        """Cached features follow the options, the weights and a bfloat16 network (float32 keys as before)."""
        options = {**asdict(self.network_config), "weights": self.weights}
        if self.dtype != torch.float32:
            options["dtype"] = str(self.dtype)
        return options_key(self.name, self.version, options)

    def extract(self, image_rgb: np.ndarray) -> Features:
        gray = to_gray_float(image_rgb)
        out = self.net(torch.from_numpy(gray)[None, None].to(self.device))
        return Features(out["keypoints"].cpu().numpy(), out["descriptors"].cpu().numpy(),
                        out["scores"].cpu().numpy(), (gray.shape[1], gray.shape[0]))

