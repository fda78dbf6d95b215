"""SuperPoint and SuperGlue equal the authors' code (magicleap/SuperGluePretrainedNetwork).

Each step of the reference is written here again from its formula, with other tools where they
exist (scipy's maximum filter for NMS, numpy's row-major ``argwhere``, float64 bilinear sampling,
a head-by-head attention loop, float64 Sinkhorn), and compared with the project's modules on
random weights that carry the official parameter names and shapes (``shared/reference``).
The only call shared with the code under test is ``torch.topk``, because the reference breaks
ties at the keypoint cut exactly as ``torch.topk`` does on its row-major candidate list.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from scipy.ndimage import maximum_filter
from scipy.special import logsumexp

from bench.paper import he_state
from shared_data import CHECKPOINT_MANIFEST
from vpr_mcap.matching.extractors.superpoint import SuperPoint, SuperPointConfig, sample_descriptors, select_keypoints
from vpr_mcap.matching.matchers.superglue import SuperGlue

torch.set_num_threads(1)
ENCODER = ["conv1a", "conv1b", "conv2a", "conv2b", "conv3a", "conv3b", "conv4a", "conv4b"]


def official_shapes(file: str) -> dict[str, list[int]]:
    if not CHECKPOINT_MANIFEST.is_file():
        pytest.skip(f"manifest {CHECKPOINT_MANIFEST} not present")
    return json.loads(CHECKPOINT_MANIFEST.read_text())[file]


def random_state(file: str, seed: int) -> dict[str, torch.Tensor]:
    """Random tensors with the official names and shapes of ``file`` (:func:`bench.paper.he_state`)."""
    return he_state(official_shapes(file), torch.Generator().manual_seed(seed))


# ---------------------------------------------------------------- SuperPoint, the reference's steps


def reference_nms(scores: np.ndarray, radius: int) -> np.ndarray:
    """The reference's two-round NMS, with a maximum filter padded by -inf (as max_pool2d pads)."""

    def window_max(x: np.ndarray) -> np.ndarray:
        return maximum_filter(x, size=2 * radius + 1, mode="constant", cval=-np.inf)

    is_max = scores == window_max(scores)
    for _ in range(2):
        suppressed = window_max(is_max.astype(np.float64)) > 0
        rest = np.where(suppressed, 0.0, scores)
        is_max |= (rest == window_max(rest)) & ~suppressed
    return np.where(is_max, scores, 0.0)


def reference_select(heat: np.ndarray, cfg: SuperPointConfig) -> tuple[np.ndarray, np.ndarray]:
    """Threshold -> row-major list -> border mask -> torch.topk; (N,2) xy, (N,) scores."""
    kept = reference_nms(heat, cfg.nms_radius)
    rc = np.argwhere(kept > cfg.keypoint_threshold)  # row-major, like torch.nonzero
    h, w = heat.shape
    b = cfg.remove_borders
    rc = rc[(rc[:, 0] >= b) & (rc[:, 0] < h - b) & (rc[:, 1] >= b) & (rc[:, 1] < w - b)]
    scores = torch.from_numpy(kept[rc[:, 0], rc[:, 1]].astype(np.float32))
    if 0 <= cfg.max_keypoints < len(rc):
        scores, top = torch.topk(scores, cfg.max_keypoints, dim=0)
        rc = rc[top.numpy()]
    return rc[:, ::-1].astype(np.float32), scores.numpy()


def reference_descriptors(xy: np.ndarray, dense: np.ndarray, s: int = 8) -> np.ndarray:
    """(D,h,w) dense map -> (N,D): the reference's grid mapping, bilinear in float64, L2 norms."""
    dense = dense / np.maximum(np.linalg.norm(dense, axis=0, keepdims=True), 1e-12)
    d, h, w = dense.shape
    u = (xy[:, 0] - s / 2 + 0.5) / (w * s - s / 2 - 0.5) * (w - 1)
    v = (xy[:, 1] - s / 2 + 0.5) / (h * s - s / 2 - 0.5) * (h - 1)
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    out = np.zeros((len(xy), d))
    for du in (0, 1):
        for dv in (0, 1):
            uu, vv = u0 + du, v0 + dv
            weight = (1 - np.abs(u - uu)) * (1 - np.abs(v - vv))
            inside = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)  # grid_sample pads with zeros
            out[inside] += weight[inside, None] * dense[:, vv[inside], uu[inside]].T
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def reference_superpoint(gray: np.ndarray, state: dict, cfg: SuperPointConfig):
    """The authors' forward pass: shared encoder, both heads, then the steps above."""
    x = torch.from_numpy(gray)[None, None]
    with torch.no_grad():
        for i, name in enumerate(ENCODER):
            x = F.relu(F.conv2d(x, state[f"{name}.weight"], state[f"{name}.bias"], padding=1))
            if i in (1, 3, 5):
                x = F.max_pool2d(x, 2, 2)
        pa = F.relu(F.conv2d(x, state["convPa.weight"], state["convPa.bias"], padding=1))
        prob = torch.softmax(F.conv2d(pa, state["convPb.weight"], state["convPb.bias"]), 1)[0, :-1].numpy()
        da = F.relu(F.conv2d(x, state["convDa.weight"], state["convDa.bias"], padding=1))
        dense = F.conv2d(da, state["convDb.weight"], state["convDb.bias"])[0].double().numpy()
    _, h, w = prob.shape  # channel 8i+j is pixel (8y+i, 8x+j) of cell (y, x)
    heat = prob.reshape(8, 8, h, w).transpose(2, 0, 3, 1).reshape(8 * h, 8 * w).astype(np.float64)
    xy, scores = reference_select(heat, cfg)
    return xy, scores, reference_descriptors(xy.astype(np.float64), dense)


def gray_images() -> dict[str, np.ndarray]:
    """Gray test images: noise, a size that is no multiple of 8, and one mostly flat (ties)."""
    rng = np.random.default_rng(5)
    flat = rng.random((192, 256), dtype=np.float32)
    flat[:, :176] = 0.4  # cells whose receptive field lies inside the flat part all score the same
    return {
        "noise": rng.random((96, 128), dtype=np.float32),
        "odd-size": rng.random((70, 101), dtype=np.float32),
        "mostly-flat": flat,
    }


def cut_inside_largest_tie(scores: np.ndarray) -> int:
    """A keypoint budget that keeps half of the most frequent score's keypoints (>= 20 tied)."""
    values, counts = np.unique(scores, return_counts=True)
    tie = values[counts.argmax()]
    assert counts.max() >= 20, "no tie to cut"
    return int((scores > tie).sum() + counts.max() // 2)


CASES = [(image, cut) for image in ("noise", "odd-size", "mostly-flat") for cut in ("none", "60")]


@pytest.mark.parametrize("image_name, cut", [*CASES, ("mostly-flat", "inside-tie")])
@pytest.mark.slow
def test_superpoint_equals_reference(image_name, cut):
    state = random_state("superpoint_v1.pth", seed=2)
    gray = gray_images()[image_name]
    max_keypoints = {"none": -1, "60": 60}.get(cut)
    if max_keypoints is None:
        _, every, _ = reference_superpoint(gray, state, SuperPointConfig(max_keypoints=-1))
        max_keypoints = cut_inside_largest_tie(every)
    cfg = SuperPointConfig(max_keypoints=max_keypoints)
    model = SuperPoint(cfg)
    model.load_state_dict(state, strict=True)
    out = model.eval()(torch.from_numpy(gray)[None, None])
    xy, scores, desc = reference_superpoint(gray, state, cfg)
    assert len(xy) == max_keypoints if cut != "none" else len(xy) > 60  # the cut is really exercised
    assert np.array_equal(out["keypoints"].numpy(), xy)  # same keypoints, same order
    np.testing.assert_allclose(out["scores"].numpy(), scores, rtol=0, atol=1e-5)
    np.testing.assert_allclose(out["descriptors"].numpy(), desc, rtol=0, atol=1e-5)


def peak_map() -> tuple[np.ndarray, dict[tuple[int, int], float]]:
    """A 64x80 map of isolated peaks (12 px apart) with known values, ties and border cases."""
    heat = np.zeros((64, 80), dtype=np.float32)
    peaks = {
        (3, 40): 0.99,  # row 3 < border 4: removed
        (4, 28): 0.98,  # row 4: kept
        (59, 16): 0.97,  # row 59 = 64 - 4 - 1: kept
        (60, 52): 0.96,  # row 60 = 64 - 4: removed
        (28, 3): 0.95,  # column 3: removed
        (40, 76): 0.94,  # column 76 = 80 - 4: removed
        (16, 75): 0.93,  # column 75: kept
    }
    for r in (16, 28, 40):
        for c in (16, 28, 40, 52, 64):
            peaks[(r, c)] = 0.5  # 15 equal peaks
    peaks[(52, 40)] = 0.8
    peaks[(52, 64)] = 0.004  # under the 0.005 threshold
    for (r, c), value in peaks.items():
        heat[r, c] = value
    return heat, peaks


def test_border_removal_and_threshold_known_answer():
    heat, peaks = peak_map()
    xy, scores = select_keypoints(torch.from_numpy(heat), SuperPointConfig(max_keypoints=-1))
    kept = {(int(y), int(x)) for x, y in xy.tolist()}
    expected = {rc for rc, v in peaks.items() if v > 0.005} - {(3, 40), (60, 52), (28, 3), (40, 76)}
    assert kept == expected
    # no cut: row-major order, as the reference lists them
    rows_cols = [(int(y), int(x)) for x, y in xy.tolist()]
    assert rows_cols == sorted(rows_cols)
    assert np.array_equal(scores.numpy(), np.array([peaks[rc] for rc in rows_cols], dtype=np.float32))


@pytest.mark.parametrize("k", [5, 9, 12])
def test_top_k_cut_with_ties_equals_reference(k):
    """Four distinct peaks above 15 equal ones: the cut falls inside the tie."""
    heat, peaks = peak_map()
    cfg = SuperPointConfig(max_keypoints=k)
    xy, scores = select_keypoints(torch.from_numpy(heat), cfg)
    ref_xy, ref_scores = reference_select(heat.astype(np.float64), cfg)
    assert np.array_equal(xy.numpy(), ref_xy) and np.array_equal(scores.numpy(), ref_scores)
    assert scores.tolist() == sorted(scores.tolist(), reverse=True)  # a cut returns descending scores
    assert np.allclose(scores[:4].numpy(), [0.98, 0.97, 0.93, 0.8]) and (scores[4:] == 0.5).all()


def test_tie_choice_depends_on_the_candidate_order():
    """Why the order matters: torch.topk keeps other tied peaks from a column-major list.

    So the test above would fail if the candidates were listed in any order but the reference's.
    """
    heat, _ = peak_map()
    cfg = SuperPointConfig(max_keypoints=9)
    ref_xy, _ = reference_select(heat.astype(np.float64), cfg)
    transposed_xy, _ = reference_select(heat.T.astype(np.float64), cfg)
    assert {tuple(p) for p in ref_xy.tolist()} != {tuple(p[::-1]) for p in transposed_xy.tolist()}


def test_nms_keeps_equal_neighbours():
    """A plateau of two equal pixels: both are maxima of their window, the reference keeps both."""
    heat = np.zeros((32, 32), dtype=np.float32)
    heat[10, 10] = heat[10, 11] = 0.7
    heat[20, 20], heat[20, 23] = 0.9, 0.6  # the smaller is suppressed
    xy, _ = select_keypoints(torch.from_numpy(heat), SuperPointConfig(max_keypoints=-1))
    assert sorted(tuple(p) for p in xy.long().tolist()) == [(10, 10), (11, 10), (20, 20)]
    assert np.array_equal(reference_nms(heat.astype(np.float64), 4) > 0, heat >= 0.7)


def test_descriptor_sampling_known_values():
    """On a field linear in the cell index, bilinear sampling returns the reference's mapped index.

    The reference maps pixel x to cell (x - 3.5) (w - 1) / (8 w - 4.5): with w = 6 pixels 3.5,
    25.25 and 47 land on cells 0, 2.5 and 5; with h = 4 pixels 3.5, 17.25 and 31 on 0, 1.5 and 3.
    """
    h, w = 4, 6
    dense = torch.zeros(1, 3, h, w)
    dense[0, 0] = torch.arange(w, dtype=torch.float32)[None].expand(h, w)
    dense[0, 1] = torch.arange(h, dtype=torch.float32)[:, None].expand(h, w)
    dense[0, 2] = 10.0
    kpts = torch.tensor([[3.5, 3.5], [25.25, 17.25], [47.0, 31.0]])
    d = sample_descriptors(kpts, dense)
    expected = torch.tensor([[0.0, 0.0, 10.0], [2.5, 1.5, 10.0], [5.0, 3.0, 10.0]])
    assert torch.allclose(d, F.normalize(expected, dim=1), atol=1e-6)


# ---------------------------------------------------------------- SuperGlue, the reference's steps


def reference_conv1x1(x: torch.Tensor, state: dict, name: str) -> torch.Tensor:
    """A 1x1 Conv1d as the matrix product it is: (B,C,N) -> (B,O,N)."""
    return torch.einsum("oc,bcn->bon", state[f"{name}.weight"][:, :, 0], x) + state[f"{name}.bias"][None, :, None]


def reference_mlp(x: torch.Tensor, state: dict, prefix: str, layers: int) -> torch.Tensor:
    """Conv1d (+ BatchNorm in eval, ReLU) x layers; Sequential indices 0, 3, 6, ... are the convs."""
    for i in range(layers):
        x = reference_conv1x1(x, state, f"{prefix}.{3 * i}")
        if i < layers - 1:
            bn = f"{prefix}.{3 * i + 1}"
            mean, var = state[f"{bn}.running_mean"], state[f"{bn}.running_var"]
            x = (x - mean[None, :, None]) / torch.sqrt(var[None, :, None] + 1e-5)
            x = torch.relu(x * state[f"{bn}.weight"][None, :, None] + state[f"{bn}.bias"][None, :, None])
    return x


def reference_attention(x: torch.Tensor, source: torch.Tensor, state: dict, prefix: str, heads: int = 4):
    """Head h owns channels h, h + heads, h + 2 heads, ... (the checkpoint's view(b, d, heads, n))."""
    q, k, v = (reference_conv1x1(t, state, f"{prefix}.proj.{i}") for i, t in enumerate((x, source, source)))
    out = torch.zeros_like(q)
    dim = q.shape[1] // heads
    for h in range(heads):
        qh, kh, vh = q[:, h::heads], k[:, h::heads], v[:, h::heads]
        weights = torch.softmax(qh.transpose(1, 2) @ kh / math.sqrt(dim), dim=-1)
        out[:, h::heads] = vh @ weights.transpose(1, 2)
    return reference_conv1x1(out, state, f"{prefix}.merge")


def reference_transport(scores: np.ndarray, alpha: float, iters: int = 100) -> np.ndarray:
    """The authors' log_optimal_transport in float64: dustbins, marginals, log-domain iterations from zero."""
    m, n = scores.shape
    z = np.full((m + 1, n + 1), alpha, dtype=np.float64)
    z[:m, :n] = scores
    log_mu = np.log(np.r_[np.ones(m), n] / (m + n))
    log_nu = np.log(np.r_[np.ones(n), m] / (m + n))
    u, v = np.zeros(m + 1), np.zeros(n + 1)
    for _ in range(iters):
        u = log_mu - logsumexp(z + v[None], axis=1)
        v = log_nu - logsumexp(z + u[:, None], axis=0)
    return z + u[:, None] + v[None] + math.log(m + n)


def reference_superglue(data0: dict, data1: dict, state: dict, iters: int = 100, threshold: float = 0.2):
    """Encoder, 18 alternating layers, projection, float64 log-space Sinkhorn, mutual matches."""
    state = {k: v.double() for k, v in state.items()}
    descs = []
    for data in (data0, data1):
        w, h = data["image_size"]
        kpts = (data["keypoints"].double() - torch.tensor([w / 2, h / 2])) / (0.7 * max(w, h))
        inputs = torch.cat([kpts.t(), data["scores"].double()[None]])[None]
        descs.append(data["descriptors"].double().t()[None] + reference_mlp(inputs, state, "kenc.encoder", 5))
    d0, d1 = descs
    for i in range(18):
        p = f"gnn.layers.{i}"
        s0, s1 = (d0, d1) if i % 2 == 0 else (d1, d0)
        m0 = reference_mlp(torch.cat([d0, reference_attention(d0, s0, state, f"{p}.attn")], 1), state, f"{p}.mlp", 2)
        m1 = reference_mlp(torch.cat([d1, reference_attention(d1, s1, state, f"{p}.attn")], 1), state, f"{p}.mlp", 2)
        d0, d1 = d0 + m0, d1 + m1
    f0, f1 = (reference_conv1x1(d, state, "final_proj")[0].numpy() for d in (d0, d1))
    scores = f0.T @ f1 / math.sqrt(256)
    m = scores.shape[0]
    log_z = reference_transport(scores, float(state["bin_score"]), iters)
    inner = log_z[:-1, :-1]
    best0, best1 = inner.argmax(1), inner.argmax(0)
    rows = np.arange(m)
    keep = (best1[best0] == rows) & (np.exp(inner[rows, best0]) > threshold)
    return log_z, np.stack([rows[keep], best0[keep]], 1)


@pytest.mark.slow
def test_superglue_equals_reference():
    """Same log assignment (float32 against float64: 1e-4 on log values up to ~40) and the same matches."""
    state = random_state("superglue_outdoor.pth", seed=4)
    for name in state:  # damp the residual updates and keep the projection near identity, so that
        if name.endswith("mlp.3.weight") or name == "kenc.encoder.12.weight":  # random weights still
            state[name] = state[name] * 0.2  # leave mutual matches above the threshold
    state["final_proj.weight"] = state["final_proj.weight"] + 8 * torch.eye(256)[:, :, None]
    state["bin_score"] = torch.tensor(0.3)
    model = SuperGlue()
    model.load_state_dict(state, strict=True)
    model.eval()
    rng = np.random.default_rng(1)
    desc = F.normalize(torch.from_numpy(rng.standard_normal((40, 256), dtype=np.float32)), dim=1)
    kpts = torch.from_numpy(rng.random((40, 2), dtype=np.float32)) * torch.tensor([128.0, 96.0])
    scores = torch.from_numpy(rng.random(40, dtype=np.float32))
    data0 = {"keypoints": kpts, "scores": scores, "descriptors": desc, "image_size": (128, 96)}
    order = rng.permutation(40)[:33]  # image 1: 33 of them, shuffled, moved 2 px, slightly changed
    noise = 0.3 * torch.from_numpy(rng.standard_normal((33, 256), dtype=np.float32))
    data1 = {
        "keypoints": kpts[order] + 2.0,
        "scores": scores[order],
        "descriptors": F.normalize(desc[order] + noise / 16, dim=1),
        "image_size": (120, 90),
    }
    out = model(data0, data1)
    log_z, matches = reference_superglue(data0, data1, state)
    assert len(matches) >= 20  # the assignment is not empty, so the comparison below means something
    np.testing.assert_allclose(out["log_assignment"].numpy(), log_z, rtol=1e-5, atol=1e-4)
    assert np.array_equal(out["matches"].numpy(), matches)


def test_matcher_feeds_superpoint_the_opencv_gray_image():
    """The authors' code is given an OpenCV uint8 grayscale image / 255; so is ours, from RGB."""
    import cv2

    from vpr_mcap.matching.extractors.superpoint import SuperPointExtractor

    rng = np.random.default_rng(8)
    rgb = cv2.GaussianBlur(rng.integers(0, 256, (64, 96, 3), dtype=np.uint8), (5, 5), 1.5)
    matcher = SuperPointExtractor(random_weights=True, max_keypoints=-1)
    features = matcher.extract(rgb)
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    direct = matcher.net(torch.from_numpy(gray)[None, None])
    assert len(features) > 10
    assert np.array_equal(features.keypoints, direct["keypoints"].numpy())
    assert np.array_equal(features.descriptors, direct["descriptors"].numpy())
