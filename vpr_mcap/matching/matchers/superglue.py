"""SuperGlue (Sarlin et al., CVPR 2020): attentional graph matching, written for this project.

Keypoint encoder (MLP on normalised x, y, score) added to the descriptors, an attentional GNN of
alternating self/cross layers (outdoor: 9 pairs, 4 heads, 256 dims), a final projection, a score
matrix with a learnable dustbin, log-domain Sinkhorn and a mutual, thresholded assignment.
Parameter names follow the authors' ``superglue_outdoor.pth`` so that it loads with ``strict=True``.
The network, then the matcher plugin around it (``superglue``: weights lookup, :class:`Features` in).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import nn

from vpr_mcap.matching.base import Features, Matches, no_matches
from vpr_mcap.matching.runtime import RuntimeOptions, autocast, compute_dtype, resolve_device
from vpr_mcap.matching.weights import WeightsOptions, load_official


@dataclass
class SuperGlueConfig:
    descriptor_dim: int = 256
    keypoint_encoder: list[int] = field(default_factory=lambda: [32, 64, 128, 256])
    num_layer_pairs: int = 9  # outdoor weights: 18 layers, self/cross alternating
    num_heads: int = 4
    sinkhorn_iterations: int = 100
    match_threshold: float = 0.2


def mlp(channels: list[int]) -> nn.Sequential:
    """1x1 Conv1d layers with BatchNorm + ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(1, len(channels)):
        layers.append(nn.Conv1d(channels[i - 1], channels[i], kernel_size=1, bias=True))
        if i < len(channels) - 1:
            layers += [nn.BatchNorm1d(channels[i]), nn.ReLU()]
    return nn.Sequential(*layers)


def normalize_keypoints(kpts: torch.Tensor, image_size: tuple[int, int]) -> torch.Tensor:
    """(N,2) pixel xy -> centred, scaled by 0.7 * max(W, H) (as the outdoor model was trained)."""
    w, h = image_size
    centre = kpts.new_tensor([w / 2, h / 2])
    return (kpts - centre) / (0.7 * max(w, h))


class KeypointEncoder(nn.Module):
    """MLP on (x, y, score) -> a descriptor-sized positional embedding."""

    def __init__(self, dim: int, layers: list[int]) -> None:
        super().__init__()
        self.encoder = mlp([3, *layers, dim])
        nn.init.constant_(self.encoder[-1].bias, 0.0)

    def forward(self, kpts: torch.Tensor, scores: torch.Tensor) -> torch.Tensor:
        """(B,N,2), (B,N) -> (B,D,N)."""
        return self.encoder(torch.cat([kpts.transpose(1, 2), scores.unsqueeze(1)], dim=1))


class MultiHeadedAttention(nn.Module):
    """Multi-head dot-product attention on (B,D,N) tensors.

    Channel c belongs to head ``c % num_heads`` (the checkpoint's layout: view as (B, D/h, h, N)).
    """

    def __init__(self, num_heads: int, dim: int) -> None:
        super().__init__()
        assert dim % num_heads == 0
        self.num_heads = num_heads
        self.head_dim = dim // num_heads
        self.merge = nn.Conv1d(dim, dim, kernel_size=1)
        self.proj = nn.ModuleList([nn.Conv1d(dim, dim, kernel_size=1) for _ in range(3)])

    def forward(self, query: torch.Tensor, key: torch.Tensor, value: torch.Tensor) -> torch.Tensor:
        """softmax(q k / sqrt(head_dim)) v per head, as fused attention on (B, heads, N, head_dim) views."""
        b = query.shape[0]
        q, k, v = (p(x).view(b, self.head_dim, self.num_heads, -1).permute(0, 2, 3, 1)
                   for p, x in zip(self.proj, (query, key, value)))
        out = F.scaled_dot_product_attention(q, k, v)  # (B, heads, N, head_dim)
        return self.merge(out.permute(0, 3, 1, 2).reshape(b, self.head_dim * self.num_heads, -1))


class AttentionalPropagation(nn.Module):
    """x + MLP([x, attention(x, source)]): one message-passing step."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.attn = MultiHeadedAttention(num_heads, dim)
        self.mlp = mlp([2 * dim, 2 * dim, dim])
        nn.init.constant_(self.mlp[-1].bias, 0.0)

    def forward(self, x: torch.Tensor, source: torch.Tensor) -> torch.Tensor:
        return self.mlp(torch.cat([x, self.attn(x, source, source)], dim=1))


class AttentionalGNN(nn.Module):
    """Alternating self (within an image) and cross (between images) propagation layers."""

    def __init__(self, dim: int, kinds: list[str], num_heads: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList([AttentionalPropagation(dim, num_heads) for _ in kinds])
        self.kinds = kinds

    def forward(self, d0: torch.Tensor, d1: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        for layer, kind in zip(self.layers, self.kinds):
            s0, s1 = (d0, d1) if kind == "self" else (d1, d0)
            d0, d1 = d0 + layer(d0, s0), d1 + layer(d1, s1)
        return d0, d1


def log_sinkhorn(scores: torch.Tensor, log_mu: torch.Tensor, log_nu: torch.Tensor, iters: int) -> torch.Tensor:
    """Sinkhorn normalisation in log space: returns Z + u + v with row/column marginals mu, nu."""
    u, v = torch.zeros_like(log_mu), torch.zeros_like(log_nu)
    for _ in range(iters):
        u = log_mu - torch.logsumexp(scores + v.unsqueeze(1), dim=2)
        v = log_nu - torch.logsumexp(scores + u.unsqueeze(2), dim=1)
    return scores + u.unsqueeze(2) + v.unsqueeze(1)


def log_optimal_transport(scores: torch.Tensor, bin_score: torch.Tensor, iters: int) -> torch.Tensor:
    """(B,M,N) scores -> (B,M+1,N+1) log assignment with a dustbin row and column.

    Real rows/columns get mass 1, the dustbin column mass M and the dustbin row mass N, so in
    ``exp(result)`` every real row and column sums to 1.
    """
    b, m, n = scores.shape
    one = scores.new_tensor(1.0)
    ms, ns = (m * one), (n * one)
    couplings = torch.cat(
        [
            torch.cat([scores, bin_score.expand(b, m, 1)], dim=2),
            bin_score.expand(b, 1, n + 1),
        ],
        dim=1,
    )
    norm = -(ms + ns).log()
    log_mu = torch.cat([norm.expand(m), ns.log()[None] + norm]).expand(b, -1)
    log_nu = torch.cat([norm.expand(n), ms.log()[None] + norm]).expand(b, -1)
    return log_sinkhorn(couplings, log_mu, log_nu, iters) - norm


def mutual_assignment(log_z: torch.Tensor, threshold: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Mutual best matches of a (M+1,N+1) log assignment whose probability exceeds ``threshold``.

    Returns indices (K,2) and their probabilities (K,).
    """
    inner = log_z[:-1, :-1]
    if inner.numel() == 0:
        return torch.zeros((0, 2), dtype=torch.long), torch.zeros(0)
    best0, idx0 = inner.max(dim=1)
    _, idx1 = inner.max(dim=0)
    rows = torch.arange(inner.shape[0])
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
        self.register_parameter("bin_score", nn.Parameter(torch.tensor(1.0)))

    @torch.no_grad()
    def forward(self, data0: dict[str, torch.Tensor], data1: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Each input: keypoints (N,2) pixels, scores (N,), descriptors (N,D), image_size (W,H) tuple."""
        descs = []
        with autocast(data0["keypoints"].device, self.dtype):
            for data in (data0, data1):
                kpts = normalize_keypoints(data["keypoints"], data["image_size"])[None]
                desc = data["descriptors"].t()[None]
                descs.append(desc + self.kenc(kpts, data["scores"][None]))
            d0, d1 = self.gnn(descs[0], descs[1])
            m0, m1 = self.final_proj(d0), self.final_proj(d1)
        m0, m1 = m0.float(), m1.float()
        scores = torch.einsum("bdn,bdm->bnm", m0, m1) / math.sqrt(self.config.descriptor_dim)
        log_z = log_optimal_transport(scores, self.bin_score, self.config.sinkhorn_iterations)[0]
        indices, probs = mutual_assignment(log_z, self.config.match_threshold)
        return {"log_assignment": log_z, "matches": indices, "scores": probs}


# ---------------------------------------------------------------------------------------- the matcher plugin

WEIGHTS_FILE = "superglue_outdoor.pth"
WEIGHTS_URL = "https://github.com/magicleap/SuperGluePretrainedNetwork/raw/master/models/weights/{}"


@dataclass
class SuperGlueMatcherConfig(SuperGlueConfig, WeightsOptions, RuntimeOptions):
    """The network's options plus where its official (outdoor) weights come from and where it runs."""


class SuperGlueMatcher:
    """SuperGlue (outdoor weights) on two SuperPoint feature sets."""

    name = "superglue"
    Config = SuperGlueMatcherConfig
    thread_safe = True  # a call changes no state: threads of one process may share one instance

    def __init__(self, **options: object) -> None:
        self.config = c = SuperGlueMatcherConfig(**options)  # type: ignore[arg-type]
        self.network_config = SuperGlueConfig(**{f: getattr(c, f) for f in SuperGlueConfig.__dataclass_fields__})
        self.device = resolve_device(c.device)
        self.dtype = compute_dtype(c.precision, self.device, safe_in_bf16=False)  # auto: fp32, unmeasured
        self.net = SuperGlue(self.network_config, self.dtype)
        self.weights = load_official(self.net, WEIGHTS_FILE, WEIGHTS_URL.format(WEIGHTS_FILE), c)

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
