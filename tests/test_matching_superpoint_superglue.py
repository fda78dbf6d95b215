"""Own SuperPoint + SuperGlue: strict loading of the official layout, invariants, Sinkhorn, assignment."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from shared_data import CHECKPOINT_MANIFEST, ROBOTCAR_FRAMES
from vpr_mcap.errors import OfflineError
from vpr_mcap.matching.extractors.superpoint import SuperPoint, SuperPointConfig, nms
from vpr_mcap.matching.matchers.superglue import SuperGlue, log_optimal_transport, mutual_assignment
from vpr_mcap.matching.methods import OFFICIAL_WEIGHT_FILES as WEIGHT_FILES
from vpr_mcap.matching.methods import get_method
from vpr_mcap.matching.methods import official_weights_present as weights_present
from vpr_mcap.matching.weights import load_checkpoint


def SuperPointSuperGlue(**options):  # the paper's method, as a test builds it
    return get_method("superpoint-superglue", options)

MANIFEST = CHECKPOINT_MANIFEST
FRAMES = ROBOTCAR_FRAMES

torch.set_num_threads(1)


def manifest() -> dict:
    if not MANIFEST.is_file():
        pytest.skip(f"manifest {MANIFEST} not present")
    return json.loads(MANIFEST.read_text())


def random_state_dict(shapes: dict[str, list[int]], seed: int) -> dict[str, torch.Tensor]:
    """Tensors with exactly the manifest's names and shapes (BatchNorm variances kept positive)."""
    g = torch.Generator().manual_seed(seed)
    state = {}
    for name, shape in shapes.items():
        if name.endswith("num_batches_tracked"):
            state[name] = torch.tensor(7, dtype=torch.long)
        elif name.endswith("running_var"):
            state[name] = torch.rand(shape, generator=g) + 0.5
        else:
            state[name] = torch.randn(shape, generator=g) * 0.1
    return state


def textured_image(h: int = 96, w: int = 128, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (h // 8, w // 8, 3), dtype=np.uint8)
    return np.kron(small, np.ones((8, 8, 1), dtype=np.uint8))


@pytest.mark.parametrize("file, cls", [("superpoint_v1.pth", SuperPoint), ("superglue_outdoor.pth", SuperGlue)])
def test_official_layout_loads_strictly(tmp_path, file, cls):
    shapes = manifest()[file]
    model = cls()
    ours = {k: list(v.shape) for k, v in model.state_dict().items()}
    assert ours == shapes  # same names, same shapes, nothing extra
    state = random_state_dict(shapes, seed=1)
    torch.save(state, tmp_path / file)
    load_checkpoint(model, tmp_path / file)
    for name, tensor in model.state_dict().items():
        assert torch.equal(tensor, state[name]), name


def test_matcher_runs_from_weight_files(tmp_path):
    for i, name in enumerate(WEIGHT_FILES):
        torch.save(random_state_dict(manifest()[name], seed=i), tmp_path / name)
    assert weights_present(tmp_path)
    m = SuperPointSuperGlue(weights_dir=tmp_path, download=False, max_keypoints=200)
    fa = m.extract(textured_image(seed=0))
    fb = m.extract(textured_image(seed=1))
    assert 0 < len(fa) <= 200 and fa.descriptors.shape == (len(fa), 256)
    matches = m.match(fa, fb)
    assert matches.indices.shape[1] == 2 and len(matches.scores) == len(matches)
    assert m.config_key() != SuperPointSuperGlue(random_weights=True, max_keypoints=200).config_key()
    torch.save(random_state_dict(manifest()[WEIGHT_FILES[0]], seed=9), tmp_path / WEIGHT_FILES[0])
    assert m.config_key() != SuperPointSuperGlue(weights_dir=tmp_path, max_keypoints=200).config_key()


def test_missing_weights_offline_error_names_directory(tmp_path):
    with pytest.raises(OfflineError) as info:
        SuperPointSuperGlue(weights_dir=tmp_path / "w", download=False)
    text = str(info.value)
    assert "\n" not in text and str(tmp_path / "w") in text and "superpoint_v1.pth" in text


def test_environment_variable_names_weights_directory(tmp_path, monkeypatch):
    for i, name in enumerate(WEIGHT_FILES):
        torch.save(random_state_dict(manifest()[name], seed=i), tmp_path / name)
    monkeypatch.setenv("VPR_MCAP_WEIGHTS", str(tmp_path))
    assert weights_present()
    monkeypatch.setenv("VPR_MCAP_WEIGHTS", str(tmp_path / "empty"))
    assert not weights_present()


def test_superpoint_invariants():
    torch.manual_seed(0)
    cfg = SuperPointConfig(max_keypoints=300)
    sp = SuperPoint(cfg).eval()
    img = torch.from_numpy(textured_image().mean(axis=2).astype(np.float32) / 255)[None, None]
    out = sp(img)
    k, s, d = out["keypoints"], out["scores"], out["descriptors"]
    assert 0 < len(k) <= 300 and d.shape == (len(k), 256) and s.shape == (len(k),)
    b = cfg.remove_borders
    assert (k[:, 0] >= b).all() and (k[:, 0] < 128 - b).all() and (k[:, 1] >= b).all() and (k[:, 1] < 96 - b).all()
    assert torch.allclose(d.norm(dim=1), torch.ones(len(k)), atol=1e-5)
    assert (s > cfg.keypoint_threshold).all()
    # after NMS no two keypoints share a (2r+1)^2 window (scores are continuous, so no ties)
    cheb = (k[:, None] - k[None]).abs().max(dim=2).values + torch.eye(len(k)) * 1e9
    assert cheb.min() > cfg.nms_radius


def test_detector_head_depth_to_space_order():
    """Channel i*8+j of the 65 must be the pixel (row i, column j) of its 8x8 cell."""
    sp = SuperPoint(SuperPointConfig(nms_radius=1, remove_borders=0, max_keypoints=-1, keypoint_threshold=0.5)).eval()
    i, j = 3, 6
    with torch.no_grad():
        sp.convPb.weight.zero_()
        sp.convPb.bias.fill_(-10.0)
        sp.convPb.bias[i * 8 + j] = 10.0
    out = sp(torch.rand(1, 1, 32, 48))
    k = out["keypoints"].long()
    assert len(k) == 4 * 6  # one per cell
    assert set((k[:, 0] % 8).tolist()) == {j} and set((k[:, 1] % 8).tolist()) == {i}


def test_nms_keeps_strict_local_maxima():
    scores = torch.zeros(1, 20, 20)
    scores[0, 5, 5], scores[0, 5, 8], scores[0, 15, 15] = 0.9, 0.8, 0.7
    kept = nms(scores, radius=4)[0]
    assert kept[5, 5] == 0.9 and kept[5, 8] == 0 and kept[15, 15] == 0.7
    assert int((kept > 0).sum()) == 2


def test_sinkhorn_marginals_in_log_space():
    torch.manual_seed(0)
    m, n = 7, 5
    log_z = log_optimal_transport(torch.randn(1, m, n) * 3, torch.tensor(0.5), iters=100)[0]
    p = log_z.exp()
    assert p.shape == (m + 1, n + 1)
    assert torch.allclose(p[:m].sum(1), torch.ones(m), atol=1e-4)  # real rows: mass 1
    assert torch.allclose(p[:, :n].sum(0), torch.ones(n), atol=1e-4)  # real columns: mass 1
    assert torch.isclose(p[m].sum(), torch.tensor(float(n)), atol=1e-3)  # dustbin row: mass N
    assert torch.isclose(p[:, n].sum(), torch.tensor(float(m)), atol=1e-3)  # dustbin column: mass M


def test_mutual_assignment_known_answer():
    p = torch.full((4, 4), 1e-3)  # 3 x 3 real block + dustbins
    p[0, 1] = 0.9  # mutual, above threshold -> match (0, 1)
    p[1, 0] = 0.5
    p[2, 0] = 0.6  # column 0 prefers row 2 -> (1, 0) is not mutual; (2, 0) is
    p[:, 2] = 0.01  # column 2 is nobody's best
    p[2, 0] = 0.6
    indices, probs = mutual_assignment(p.log(), threshold=0.2)
    assert indices.tolist() == [[0, 1], [2, 0]]
    assert torch.allclose(probs, torch.tensor([0.9, 0.6]))
    indices, _ = mutual_assignment(p.log(), threshold=0.7)
    assert indices.tolist() == [[0, 1]]


def test_superglue_outputs_are_mutual_and_thresholded():
    torch.manual_seed(0)
    sg = SuperGlue().eval()
    with torch.no_grad():  # GNN updates and positional code off, final projection = 20 * identity:
        for layer in sg.gnn.layers:  # scores become 25 * cosine, so identical sets match i <-> i
            layer.mlp[-1].weight.zero_()
        last = sg.kenc.encoder[-1]
        assert isinstance(last, torch.nn.Conv1d)
        last.weight.zero_()
        sg.final_proj.weight.copy_(20 * torch.eye(256)[:, :, None])
        sg.final_proj.bias.zero_()
    n = 40
    kpts = torch.rand(n, 2) * torch.tensor([128.0, 96.0])
    desc = torch.nn.functional.normalize(torch.randn(n, 256), dim=1)
    data = {"keypoints": kpts, "scores": torch.rand(n), "descriptors": desc, "image_size": (128, 96)}
    out = sg(data, dict(data))
    log_z, idx, probs = out["log_assignment"], out["matches"], out["scores"]
    assert log_z.shape == (n + 1, n + 1) and torch.isfinite(log_z).all()
    assert idx.tolist() == [[i, i] for i in range(n)]
    assert len(set(idx[:, 0].tolist())) == len(idx) and len(set(idx[:, 1].tolist())) == len(idx)
    assert (probs > 0.2).all()
    inner = log_z[:-1, :-1]
    assert (inner.argmax(1)[idx[:, 0]] == idx[:, 1]).all() and (inner.argmax(0)[idx[:, 1]] == idx[:, 0]).all()


@pytest.mark.skipif(not weights_present(), reason="official SuperPoint/SuperGlue weights not present")
def test_official_checkpoints_match_real_frames():
    import cv2

    from vpr_mcap.matching.preprocess import resize

    m = SuperPointSuperGlue(download=False)
    K = np.array([[983.044, 0, 643.646], [0, 983.044, 493.378], [0, 0, 1]])
    imgs = [resize(cv2.imread(str(FRAMES / f))[:, :, ::-1].copy(), K, 640)[0] for f in ("day0.jpg", "day1.jpg")]
    fa, fb = m.extract(imgs[0]), m.extract(imgs[1])
    assert len(fa) > 500
    assert len(m.match(fa, fb)) > 20


def test_no_keypoints_gives_empty_features_and_matches():
    m = SuperPointSuperGlue(random_weights=True, keypoint_threshold=1.0)  # no score can pass (probabilities < 1)
    f = m.extract(np.zeros((64, 96, 3), np.uint8))
    assert f.keypoints.shape == (0, 2) and f.descriptors.shape == (0, 256)
    assert len(m.match(f, f)) == 0


def _shared_keypoints(a, b) -> tuple[float, float]:
    """Share of a's keypoints also in b, and the least cosine between their descriptors there."""
    where = {tuple(p): i for i, p in enumerate(b.keypoints.tolist())}
    pairs = [(i, where[tuple(p)]) for i, p in enumerate(a.keypoints.tolist()) if tuple(p) in where]
    cos = min(float(a.descriptors[i] @ b.descriptors[j]) for i, j in pairs)
    return len(pairs) / len(a), cos


def test_superpoint_bf16_extractor_close_to_fp32_with_its_own_cache_key():
    """--precision bf16 reaches SuperPoint: its convolutions in bfloat16, the keypoints mostly the float32
    ones (the top-k cut and NMS see rounded scores), descriptors close; cached apart from float32 features,
    whose key is the one it always was."""
    from dataclasses import asdict

    from vpr_mcap.matching.base import options_key

    image = np.kron(textured_image(96, 128, seed=3), np.ones((2, 2, 1), dtype=np.uint8))
    fp32 = SuperPointSuperGlue(random_weights=True, max_keypoints=300)
    bf16 = get_method("superpoint-superglue", {"random_weights": True, "max_keypoints": 300},
                      runtime={"precision": "bf16", "device": "cpu"})
    bf16.extractor.net.load_state_dict(fp32.extractor.net.state_dict())
    assert bf16.extractor.dtype == torch.bfloat16 and fp32.extractor.dtype == torch.float32
    a, b = fp32.extract(image), bf16.extract(image)
    share, cos = _shared_keypoints(a, b)
    assert len(a) == 300 and share >= 0.8 and cos >= 0.99
    assert b.descriptors.dtype == np.float32 and np.allclose(np.linalg.norm(b.descriptors, axis=1), 1, atol=1e-5)
    ext = fp32.extractor
    assert fp32.config_key() == options_key(ext.name, ext.version, {**asdict(ext.network_config), "weights": "random"})
    assert bf16.config_key() != fp32.config_key()


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_superpoint_onednn_layout_equals_the_plain_path(monkeypatch, dtype):
    """On a CPU the convolutions run on oneDNN tensors; elsewhere (CUDA, no oneDNN) as plain NCHW calls under
    autocast. Both give the same keypoints, and in float32 the same scores and descriptors to float32 rounding.

    The two paths are two oneDNN algorithms (or oneDNN and ATen's): on an AVX-512 CPU they happen to give the same
    bits, on an AVX2 one (tests/cpu_emulation.py) they sum each 3x3xC window in another order, which moved the
    scores by 2 float32 ulps (3.7e-9 of 0.0165) and the descriptors by 4 (3.0e-8 of 0.12). Bound: eight layers,
    each a sum of up to 9 x 128 products reordered, sqrt(1152) x 6e-8 = 2e-6 relative a layer, so 1e-5 relative
    (1e-6 absolute for the unit-norm descriptors' entries near 0); a wrong path (a weight transposed, another
    padding) moves them by 1e-2 or more."""
    from vpr_mcap.matching.extractors import superpoint

    torch.manual_seed(2)
    net = SuperPoint(SuperPointConfig(max_keypoints=200), dtype=dtype).eval()
    image = torch.from_numpy(textured_image(seed=4).mean(axis=2).astype(np.float32) / 255)[None, None]
    fast = net(image)
    monkeypatch.setattr(superpoint, "onednn_layout", lambda image, dtype: False)
    plain = net(image)
    if dtype == torch.float32:
        assert torch.equal(fast["keypoints"], plain["keypoints"]) and len(fast["keypoints"]) > 100  # pixels: exact
        for k in ("scores", "descriptors"):
            np.testing.assert_allclose(fast[k].numpy(), plain[k].numpy(), rtol=1e-5, atol=1e-6, err_msg=k)
    else:
        same = (fast["keypoints"][:, None] == plain["keypoints"][None]).all(-1).any(1).float().mean()
        assert same >= 0.95 and len(fast["keypoints"]) == len(plain["keypoints"])


@pytest.mark.parametrize("shape", [(1, 7, 5), (1, 33, 17), (2, 3, 200), (1, 96, 128)])
def test_window_max_equals_square_max_pool(shape):
    """NMS's separable, doubling window maximum is a square max-pool padded by -inf, for every radius."""
    from vpr_mcap.matching.extractors.superpoint import window_max

    x = torch.rand(shape)
    x[..., 0, 0] = 2.0  # a maximum on the border
    for radius in range(1, 6):
        assert torch.equal(window_max(x, radius), F.max_pool2d(x, 2 * radius + 1, stride=1, padding=radius))
