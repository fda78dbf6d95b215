"""SuperGlue (Sarlin et al., CVPR 2020): attentional graph matching, written for this project.

Keypoint encoder (MLP on normalised x, y, score) added to the descriptors, an attentional GNN of
alternating self/cross layers (outdoor: 9 pairs, 4 heads, 256 dims), a final projection, a score
matrix with a learnable dustbin, Sinkhorn normalisation and a mutual, thresholded assignment.
Parameter names follow the authors' ``superglue_outdoor.pth`` so that it loads with ``strict=True``.

Computed for a CPU (docs/benchmarks.md, "Paper setting"): the 1x1 convolutions as matrix products on
(N, D) token rows, both images through one product, each attention head a contiguous block for fused
attention; the authors' 100 log-domain Sinkhorn iterations as matrix-vector products on an absorbed
exp-domain kernel, with their answer to float32 rounding on any scores
(tests/test_matching_superglue_transport.py). The network, then the matcher plugin around it
(``superglue``: weights lookup, :class:`Features` in).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from vpr_mcap.config import check, setting
from vpr_mcap.matching.base import Features, Matches, no_matches
from vpr_mcap.matching.cores import lent_cores
from vpr_mcap.matching.runtime import autocast
from vpr_mcap.matching.weights import OfficialNetwork, OfficialOptions


@dataclass
class SuperGlueConfig:
    descriptor_dim: int = setting(256, ge=1, le=4096)  # the checkpoint's; another size loads no weights
    keypoint_encoder: list[int] = setting(default_factory=lambda: [32, 64, 128, 256], ge=1, le=4096)
    num_layer_pairs: int = setting(9, ge=1, le=64)  # outdoor weights: 18 layers, self/cross alternating
    num_heads: int = setting(4, ge=1, le=64)
    sinkhorn_iterations: int = setting(100, ge=0, le=10_000)
    match_threshold: float = setting(0.2, ge=0, le=1)  # on the assignment's probabilities

    def __post_init__(self) -> None:
        check(self)  # a value given as an option (extractor_options, ...) is checked here, one line naming it


def mlp(channels: list[int], zero_last_bias: bool = False) -> nn.Sequential:
    """1x1 Conv1d layers with BatchNorm + ReLU between them (none after the last): the checkpoint's layout."""
    layers: list[nn.Module] = []
    for i in range(1, len(channels)):
        last = nn.Conv1d(channels[i - 1], channels[i], kernel_size=1, bias=True)
        layers.append(last)
        if i < len(channels) - 1:
            layers += [nn.BatchNorm1d(channels[i]), nn.ReLU()]
        elif zero_last_bias and last.bias is not None:
            nn.init.constant_(last.bias, 0.0)
    return nn.Sequential(*layers)


def linear_of(conv: nn.Module, bn: nn.Module | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """A 1x1 Conv1d as the (out, in) matrix and bias of a linear layer, an eval-mode BatchNorm after it folded in."""
    assert isinstance(conv, nn.Conv1d) and conv.bias is not None, conv  # mlp()'s layers: Module to a type checker
    weight, bias = conv.weight[:, :, 0], conv.bias
    if bn is not None:
        assert isinstance(bn, nn.BatchNorm1d) and bn.running_var is not None and bn.running_mean is not None, bn
        scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
        weight, bias = weight * scale[:, None], (bias - bn.running_mean) * scale + bn.bias
    return weight, bias


def mlp_tokens(seq: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """:func:`mlp` on (N, C) token rows: each 1x1 conv (BatchNorm folded) a matrix product, ReLU between."""
    modules = list(seq)
    for i, module in enumerate(modules):
        if isinstance(module, nn.Conv1d):
            bn = modules[i + 1] if i + 1 < len(modules) and isinstance(modules[i + 1], nn.BatchNorm1d) else None
            x = F.linear(x, *linear_of(module, bn))
        elif isinstance(module, nn.ReLU):
            x = F.relu_(x)
    return x


def normalize_keypoints(kpts: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
    """(N,2) pixel xy -> centred, scaled by 0.7 * max(W, H) (as the outdoor model was trained)."""
    w, h = image_size
    centre = kpts.new_tensor([w / 2, h / 2])
    return (kpts - centre) / (0.7 * max(w, h))


class KeypointEncoder(nn.Module):
    """MLP on (x, y, score) -> a descriptor-sized positional embedding."""

    def __init__(self, dim: int, layers: list[int]) -> None:
        super().__init__()
        self.encoder = mlp([3, *layers, dim], zero_last_bias=True)

    def forward(self, kpts: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
        """(N,2) normalised xy, (N,) scores -> (N,D) token rows."""
        return mlp_tokens(self.encoder, torch.cat([kpts, scores[:, None]], dim=1))


class MultiHeadedAttention(nn.Module):
    """Multi-head dot-product attention; the checkpoint puts channel c in head ``c % num_heads``.

    The forward pass runs on (N, D) token rows with the projections' output channels (and the merge's
    input channels) reordered head-major, so that each head is a contiguous (N, head_dim) block for
    fused attention: the same products and sums as the channel-interleaved layout, in another order.
    """

    def __init__(self, num_heads: int, dim: int) -> None:
        super().__init__()
        assert dim % num_heads == 0
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.merge = nn.Conv1d(dim, dim, kernel_size=1)
        self.proj = nn.ModuleList([nn.Conv1d(dim, dim, kernel_size=1) for _ in range(3)])

    def head_major(self) -> torch.Tensor:
        """Channel order: head 0's channels, then head 1's, ... (the checkpoint interleaves them)."""
        c = torch.arange(self.num_heads * self.head_dim, device=self.merge.weight.device)
        return (c % self.head_dim) * self.num_heads + c // self.head_dim

    def project(self, x: torch.Tensor) -> torch.Tensor:
        """(N, D) tokens -> (3, heads, N, head_dim): query, key and value of every token, one matrix product."""
        order = self.head_major()
        weights, biases = zip(*(linear_of(p) for p in self.proj), strict=True)
        qkv = F.linear(x, torch.cat([w[order] for w in weights]), torch.cat([b[order] for b in biases]))
        return qkv.view(-1, 3, self.num_heads, self.head_dim).permute(1, 2, 0, 3)

    def forward(self, q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """softmax(q k / sqrt(head_dim)) v on (heads, N, head_dim) projections -> (N, D) head-major, unmerged."""
        out = F.scaled_dot_product_attention(q.contiguous()[None], k.contiguous()[None], v.contiguous()[None])[0]
        return out.transpose(0, 1).reshape(q.shape[1], -1)

    def merge_head_major(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The merge layer's matrix (input channels head-major) and bias."""
        weight, bias = linear_of(self.merge)
        return weight[:, self.head_major()], bias


class AttentionalPropagation(nn.Module):
    """x + MLP([x, attention(x, source)]): one message-passing step."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.attn = MultiHeadedAttention(num_heads, dim)
        self.mlp = mlp([2 * dim, 2 * dim, dim], zero_last_bias=True)

    def forward(self, x: torch.Tensor, m: int, cross: bool) -> torch.Tensor:
        """Both images' tokens, (M+N, D) with image 0 in the first ``m`` rows, updated; each image's source is
        itself, or with ``cross`` the other image.

        The weights are shared by the images, so each product runs once on both; the merge is folded into the
        MLP's first layer (W1 [x, merge(h)] = W1x x + (W1m Wmerge) h + W1m bmerge), one product fewer.
        """
        q, k, v = self.attn.project(x)
        own, other = slice(0, m), slice(m, None)
        src0, src1 = (other, own) if cross else (own, other)
        heads = torch.cat([self.attn(q[:, own], k[:, src0], v[:, src0]),
                           self.attn(q[:, other], k[:, src1], v[:, src1])])
        w_x, w_heads, bias = self.first_layer(x.device)
        hidden = torch.addmm(torch.addmm(bias, x, w_x.t()), heads, w_heads.t()).relu_()
        return x + F.linear(hidden, *linear_of(self.mlp[-1]))

    def first_layer(self, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The MLP's first layer (BatchNorm folded) split into its x part and its message part with the merge
        folded in: matrices for x and for the heads, and the bias; folded in float32 (outside any autocast)."""
        with torch.autocast(device.type, enabled=False):
            weight, bias = linear_of(self.mlp[0], self.mlp[1])
            w_x, w_message = weight.split(weight.shape[1] // 2, dim=1)
            w_merge, b_merge = self.attn.merge_head_major()
            return w_x, w_message @ w_merge, bias + w_message @ b_merge


class AttentionalGNN(nn.Module):
    """Alternating self (within an image) and cross (between images) propagation layers."""

    def __init__(self, dim: int, kinds: list[str], num_heads: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList([AttentionalPropagation(dim, num_heads) for _ in kinds])
        self.kinds = kinds

    def forward(self, d0: torch.Tensor, d1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(M,D), (N,D) token rows through every layer."""
        x = torch.cat([d0, d1])
        for layer, kind in zip(self.layers, self.kinds, strict=True):
            with lent_cores():  # products and attention: the same bits at any thread count
                x = layer(x, len(d0), cross=kind == "cross")
        return x[: len(d0)], x[len(d0):]


# -------------------------------------------------------------------------------------- the optimal transport

# The exp-domain Sinkhorn below keeps a float32 kernel exp(Z + f + g) around float64 potentials (f, g) it
# absorbed, so that no entry exceeds 1; exponents under EXP_FLOOR are raised to it, and a scaling exp(v - g)
# or exp(u - f) is kept within exp(+-MAX_DRIFT) by re-absorbing: so no product in a matrix-vector sum is ever
# subnormal (exp(-64 - 16) > 2**-126) and each of the n terms of a sum is overstated by at most
# exp(EXP_FLOOR) times the largest scaling. A row (column) whose sum is not at least 1 / SUM_RELATIVE_ERROR
# times that bound is updated in the log domain instead, so every sum has relative error under
# SUM_RELATIVE_ERROR plus float32 rounding: the potentials are the log-domain ones to about 1e-6, and the log
# assignment Z + u + v is rounded to float32 once, from float64.
EXP_FLOOR = -64.0
MAX_DRIFT = 16.0
SUM_RELATIVE_ERROR = 1e-7
SUM_BLOCK = 128  # rows per partial column sum (kernel_sums)
CHUNK_ROWS = 32  # rows (or columns) per float64 pass: its temporaries stay in a core's L2 cache at N = 4097


def chunks(n: int) -> Iterator[slice]:
    """Consecutive slices of at most CHUNK_ROWS covering range(n)."""
    return (slice(i, min(i + CHUNK_ROWS, n)) for i in range(0, n, CHUNK_ROWS))


def absorbed_kernel(z: torch.Tensor, f: torch.Tensor, g: torch.Tensor, out: torch.Tensor | None) -> torch.Tensor:
    """exp(max(Z + f_i + g_j, EXP_FLOOR)) as float32, the exponent summed in float64; rows padded with zeros
    to a multiple of SUM_BLOCK (for :func:`kernel_sums`), written into ``out`` when given."""
    if out is None:
        out = z.new_empty((-(-len(z) // SUM_BLOCK) * SUM_BLOCK, z.shape[1]))
        out[len(z):] = 0
    for rows in chunks(len(z)):
        out[rows] = (z[rows].double() + f[rows, None] + g[None, :]).clamp_(min=EXP_FLOOR).float().exp_()
    return out


def kernel_sums(kernel: torch.Tensor, scaling: torch.Tensor, dim: int, rows: int) -> torch.Tensor:
    """Row sums (``dim`` 1) of kernel * scaling[None] or column sums (``dim`` 0) of kernel * scaling[:, None], float64.

    A column sum runs down the rows, which a matrix-vector product adds one after another (relative error
    growing with the row count: 2e-6 at 4097 rows); it is summed per block of SUM_BLOCK rows, then the blocks
    in float64 (8e-8), at the same speed."""
    if dim == 1:
        return torch.mv(kernel[:rows], scaling.float()).double()
    padded = kernel.new_zeros(len(kernel))
    padded[:rows] = scaling
    blocks = len(kernel) // SUM_BLOCK
    partial = torch.bmm(padded.view(blocks, 1, SUM_BLOCK), kernel.view(blocks, SUM_BLOCK, -1))
    return partial.sum(dim=0, dtype=torch.float64)[0]


def log_domain_update(z: torch.Tensor, lines: torch.Tensor, log_marginal: torch.Tensor, other: torch.Tensor,
                      dim: int) -> torch.Tensor:
    """log_marginal - logsumexp(Z + other) in float64 for the given rows (``dim`` 1) or columns (``dim`` 0)."""
    out = torch.empty(len(lines), dtype=torch.float64, device=z.device)
    for part in chunks(len(lines)):
        block = z.index_select(1 - dim, lines[part]).double()
        block = block if dim == 1 else block.t()
        out[part] = log_marginal[lines[part]] - torch.logsumexp(block + other[None, :], dim=1)
    return out


def scaled_update(z: torch.Tensor, kernel: torch.Tensor, log_marginal: torch.Tensor, own: torch.Tensor,
                  other_shift: torch.Tensor, other: torch.Tensor, dim: int) -> torch.Tensor:
    """One half-iteration along ``dim`` (1: rows, 0: columns): log_marginal - logsumexp(Z + other), from the
    kernel's matrix-vector product where its sum is safe, in the log domain where it is not.

    ``own`` is the absorbed potential on this side (f for rows), ``other_shift`` that of the other side (g) and
    ``other`` the other side's current potential (v); all float64."""
    scaling = torch.exp(other - other_shift)
    sums = kernel_sums(kernel, scaling, dim, len(z))
    bound = len(scaling) * math.exp(EXP_FLOOR) * max(float(scaling.max()), 1.0) / SUM_RELATIVE_ERROR
    updated = log_marginal + own - torch.log(sums)
    unsafe = torch.nonzero(sums < bound).flatten()
    if len(unsafe):
        updated[unsafe] = log_domain_update(z, unsafe, log_marginal, other, dim)
    return updated


def drifted(potential: torch.Tensor, absorbed: torch.Tensor) -> bool:
    """True when exp(potential - absorbed) would leave exp(+-MAX_DRIFT): time to absorb it into the kernel."""
    return bool((potential - absorbed).abs().max() > MAX_DRIFT)


def sinkhorn_potentials(z: torch.Tensor, log_mu: torch.Tensor, log_nu: torch.Tensor,
                        iters: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The float64 potentials (u, v) after ``iters`` of the authors' log-domain iterations
    (u = log_mu - logsumexp(Z + v) over columns, then v = log_nu - logsumexp(Z + u) over rows, from zero) on
    a (M,N) float32 matrix, with two matrix-vector products an iteration on an absorbed kernel (notes above).

    The first row update is taken around each row's maximum, as logsumexp itself does; afterwards the
    kernel is rebuilt around the current potentials only when a scaling drifts out of range."""
    log_mu, log_nu = log_mu.double(), log_nu.double()
    u, v = torch.zeros_like(log_mu), torch.zeros_like(log_nu)
    if iters == 0:
        return u, v
    f, g = -z.max(dim=1).values.double(), torch.zeros_like(log_nu)
    kernel = absorbed_kernel(z, f, g, None)
    for _ in range(iters):
        if drifted(v, g):
            f, g = u, v
            kernel = absorbed_kernel(z, f, g, kernel)
        u = scaled_update(z, kernel, log_mu, f, g, v, dim=1)
        if drifted(u, f):
            f, g = u, v
            kernel = absorbed_kernel(z, f, g, kernel)
        v = scaled_update(z, kernel, log_nu, g, f, u, dim=0)
    return u, v


def log_optimal_transport(scores: torch.Tensor, bin_score: torch.Tensor, iters: int) -> torch.Tensor:
    """(B,M,N) scores -> (B,M+1,N+1) float32 log assignment with a dustbin row and column.

    Real rows/columns get mass 1, the dustbin column mass M and the dustbin row mass N, so in
    ``exp(result)`` every real row and column sums to 1.
    """
    b, m, n = scores.shape
    norm = -math.log(m + n)
    couplings = scores.new_empty((b, m + 1, n + 1), dtype=torch.float32)
    couplings[:, :m, :n] = scores
    couplings[:, :m, n] = couplings[:, m, :] = bin_score.to(torch.float32)
    log_mu = torch.full((m + 1,), norm, dtype=torch.float64, device=scores.device)
    log_nu = torch.full((n + 1,), norm, dtype=torch.float64, device=scores.device)
    log_mu[m], log_nu[n] = math.log(n) + norm, math.log(m) + norm
    for z in couplings:  # in place, one float32 rounding of the float64 Z + u + v - norm
        u, v = sinkhorn_potentials(z, log_mu, log_nu, iters)
        for rows in chunks(m + 1):
            z[rows] = z[rows].double() + u[rows, None] + (v - norm)[None, :]
    return couplings


def mutual_assignment(log_z: torch.Tensor, threshold: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Mutual best matches of a (M+1,N+1) log assignment whose probability exceeds ``threshold``.

    Returns indices (K,2) and their probabilities (K,).
    """
    inner = log_z[:-1, :-1]
    if inner.numel() == 0:
        return torch.zeros((0, 2), dtype=torch.long), torch.zeros(0)
    best0, idx0 = inner.max(dim=1)
    _, idx1 = inner.max(dim=0)
    rows = torch.arange(inner.shape[0], device=inner.device)
    prob = best0.exp()
    keep = (idx1[idx0] == rows) & (prob > threshold)
    return torch.stack([rows[keep], idx0[keep]], dim=1), prob[keep]


class SuperGlue(nn.Module):
    """Two SuperPoint feature sets -> log assignment (M+1,N+1) and the matches it implies."""

    def __init__(self, config: SuperGlueConfig | None = None, dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        self.config = c = config or SuperGlueConfig()
        self.dtype = dtype  # of the encoder and the GNN; the scores and the transport are float32
        self.kenc = KeypointEncoder(c.descriptor_dim, c.keypoint_encoder)
        self.gnn = AttentionalGNN(c.descriptor_dim, ["self", "cross"] * c.num_layer_pairs, c.num_heads)
        self.final_proj = nn.Conv1d(c.descriptor_dim, c.descriptor_dim, kernel_size=1)
        self.bin_score = nn.Parameter(torch.tensor(1.0))

    @torch.no_grad()
    def forward(self, data0: dict[str, Any], data1: dict[str, Any]) -> dict[str, torch.Tensor]:
        """Each input: keypoints (N,2) pixels, scores (N,), descriptors (N,D), image_size (W,H) tuple."""
        tokens = []
        with autocast(data0["keypoints"].device, self.dtype):
            for data in (data0, data1):
                kpts = normalize_keypoints(data["keypoints"], data["image_size"])
                tokens.append(data["descriptors"] + self.kenc(kpts, data["scores"]))
            d0, d1 = self.gnn(*tokens)
            weight, bias = linear_of(self.final_proj)
            m0, m1 = F.linear(d0, weight, bias), F.linear(d1, weight, bias)
        # 1/sqrt(256) = 1/16 is a power of two: scaling m0 first gives the same floats as scaling the product
        scores = (m0.float() / math.sqrt(self.config.descriptor_dim)) @ m1.float().t()
        log_z = log_optimal_transport(scores[None], self.bin_score, self.config.sinkhorn_iterations)[0]
        indices, probs = mutual_assignment(log_z, self.config.match_threshold)
        return {"log_assignment": log_z, "matches": indices, "scores": probs}


# ---------------------------------------------------------------------------------------- the matcher plugin


@dataclass
class SuperGlueMatcherConfig(SuperGlueConfig, OfficialOptions):
    """The network's options plus where its official (outdoor) weights come from and where it runs."""


class SuperGlueMatcher(OfficialNetwork):
    """SuperGlue (outdoor weights) on two SuperPoint feature sets; precision ``auto`` keeps float32 (unmeasured)."""

    name = "superglue"
    Config = SuperGlueMatcherConfig
    Network, NetworkConfig, WEIGHTS_FILE = SuperGlue, SuperGlueConfig, "superglue_outdoor.pth"

    def match(self, a: Features, b: Features) -> Matches:
        if len(a) == 0 or len(b) == 0:
            return no_matches()
        out = self.net(self._tensors(a), self._tensors(b))
        return Matches(out["matches"].cpu().numpy(), out["scores"].cpu().numpy())

    def _tensors(self, f: Features) -> dict:
        return {
            "keypoints": torch.from_numpy(f.keypoints).to(self.device),
            "scores": torch.from_numpy(f.scores).to(self.device),
            "descriptors": torch.from_numpy(f.descriptors).to(self.device),
            "image_size": f.image_size,
        }
