"""SuperGlue's optimal transport against a float64 log-domain Sinkhorn (the authors' iterations) on hostile scores.

The exp-domain solver (``matchers/superglue.py``) must give the log assignment of the authors' 100 log-domain
iterations wherever ``exp`` of the scores would under- or overflow in float32: large score ranges, peaky
rows and columns, rows and columns that belong to the dustbin, extreme dustbin scores, M != N, M or N = 1.
The tolerance is float32's own: the float64 answer rounded to float32 is off by up to half a unit in the last
place (3e-5 at 1000), so the check is |ours - float64| <= 2e-5 + 2.5e-7 |float64| (about two units).
"""

from __future__ import annotations

import math
import zlib

import numpy as np
import pytest
import torch

from tests.test_matching_superpoint_reference import reference_transport as float64_transport
from vpr_mcap.matching.matchers import superglue
from vpr_mcap.matching.matchers.superglue import log_optimal_transport

torch.set_num_threads(1)
ATOL, RTOL = 2e-5, 2.5e-7


def hostile(name: str) -> tuple[np.ndarray, float]:
    """Scores (float32 values) and a dustbin score; every case but the first puts exp out of float32's range."""
    rng = np.random.default_rng(zlib.crc32(name.encode()))
    noise = lambda m, n, std=3.0: rng.standard_normal((m, n)) * std
    alpha = 1.0
    if name == "random std 3":  # the network's usual range: no fallback needed
        s = noise(300, 280)
    elif name == "random std 50":
        s = noise(300, 280, 50.0)
    elif name == "uniform +-10000":
        s = rng.uniform(-1e4, 1e4, (60, 70))
    elif name == "peaky diagonal +-100":
        s = np.full((200, 200), -100.0)
        np.fill_diagonal(s, 100.0)
    elif name == "all-dustbin rows":
        s = noise(200, 150)
        s[:50] -= 1000.0
    elif name == "all-dustbin columns":
        s = noise(200, 150)
        s[:, :40] -= 1000.0
    elif name == "half the rows +90":  # exp(scores - global max) underflows for the other half
        s = noise(200, 150)
        s[:100] += 90.0
    elif name == "one column +500":
        s = noise(200, 150)
        s[:, 7] += 500.0
    elif name == "column ramp 0..3000":
        s = noise(150, 150) + np.linspace(0.0, 3000.0, 150)[None]
    elif name == "M=1":
        s = noise(1, 300, 20.0)
    elif name == "N=1":
        s = noise(300, 1, 20.0)
    elif name == "1x1":
        s = np.array([[5.0]])
    elif name == "7x900":
        s = noise(7, 900, 10.0)
    elif name == "900x7":
        s = noise(900, 7, 10.0)
    elif name == "dustbin score +80":
        s, alpha = noise(100, 120), 80.0
    elif name == "dustbin score -80":
        s, alpha = noise(100, 120), -80.0
    elif name == "700x600 peaky":  # several kernel chunks and a padded last block of rows
        s = noise(700, 600, 40.0)
    else:
        raise KeyError(name)
    return s.astype(np.float32), alpha


CASES = ["random std 3", "random std 50", "uniform +-10000", "peaky diagonal +-100", "all-dustbin rows",
         "all-dustbin columns", "half the rows +90", "one column +500", "column ramp 0..3000", "M=1", "N=1", "1x1",
         "7x900", "900x7", "dustbin score +80", "dustbin score -80", "700x600 peaky"]


def solve(scores: np.ndarray, alpha: float) -> np.ndarray:
    out = log_optimal_transport(torch.from_numpy(scores)[None], torch.tensor(alpha), iters=100)
    assert out.dtype == torch.float32 and out.shape == (1, scores.shape[0] + 1, scores.shape[1] + 1)
    return out[0].double().numpy()


def fallback_lines(monkeypatch) -> list[int]:
    """Records how many rows or columns each call of the solver's log-domain fallback recomputes."""
    lines: list[int] = []
    original = superglue.log_domain_update
    monkeypatch.setattr(superglue, "log_domain_update", lambda *a: lines.append(len(a[1])) or original(*a))
    return lines


@pytest.mark.parametrize("name", CASES)
@pytest.mark.slow
def test_transport_equals_float64_log_domain(name, monkeypatch):
    scores, alpha = hostile(name)
    redone = fallback_lines(monkeypatch)
    ours = solve(scores, alpha)
    assert np.isfinite(ours).all()
    np.testing.assert_allclose(ours, float64_transport(scores.astype(np.float64), alpha), rtol=RTOL, atol=ATOL)
    if name == "random std 3":
        assert not redone  # the usual case runs on matrix-vector products alone


@pytest.mark.parametrize("name", ["random std 50", "uniform +-10000", "all-dustbin rows", "column ramp 0..3000",
                                  "N=1", "700x600 peaky"])
@pytest.mark.slow
def test_log_domain_fallback_equals_float64(name, monkeypatch):
    """The guard for sums too small to trust, which the drift rule and the dustbins leave almost idle: raising the
    exponent floor raises the bound, so that some (at the highest floor nearly all) row and column updates fall
    below it and are recomputed in the log domain; the answer stays the float64 one at every floor."""
    scores, alpha = hostile(name)
    exact = float64_transport(scores.astype(np.float64), alpha)
    every = 100 * (scores.shape[0] + scores.shape[1] + 2)  # rows and columns updated in 100 iterations
    shares = []
    for floor in (-20.0, -26.0, -32.0, -38.0, -44.0):
        monkeypatch.setattr(superglue, "EXP_FLOOR", floor)
        redone = fallback_lines(monkeypatch)
        np.testing.assert_allclose(solve(scores, alpha), exact, rtol=RTOL, atol=ATOL, err_msg=f"floor {floor}")
        shares.append(sum(redone) / every)
        monkeypatch.undo()
    assert shares[0] > 0.9 and any(0.01 < s < 0.9 for s in shares), shares  # all, and a part of them


@pytest.mark.slow
def test_authors_float32_log_domain_misses_the_tolerance_on_wide_ranges():
    """Why the solver sums its potentials in float64: the authors' float32 iterations (Z + v rounded to float32
    before each logsumexp) are off by far more than float32's rounding where the scores span thousands."""
    scores, alpha = hostile("uniform +-10000")
    m, n = scores.shape
    z = torch.full((m + 1, n + 1), alpha)
    z[:m, :n] = torch.from_numpy(scores)
    norm = -math.log(m + n)
    log_mu = torch.tensor([norm] * m + [math.log(n) + norm])
    log_nu = torch.tensor([norm] * n + [math.log(m) + norm])
    u, v = torch.zeros(m + 1), torch.zeros(n + 1)
    for _ in range(100):
        u = log_mu - torch.logsumexp(z + v[None], dim=1)
        v = log_nu - torch.logsumexp(z + u[:, None], dim=0)
    authors = (z + u[:, None] + v[None] - norm).double().numpy()
    exact = float64_transport(scores.astype(np.float64), alpha)
    assert not np.allclose(authors, exact, rtol=RTOL, atol=ATOL)
    np.testing.assert_allclose(solve(scores, alpha), exact, rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("iters", [0, 1, 2])
def test_few_iterations_equal_the_log_domain_iterates(iters):
    """Not only the fixed point: after 0, 1 and 2 iterations the log assignment is the authors' iterate."""
    scores, alpha = hostile("random std 50")
    np.testing.assert_allclose(solve_iters(scores, alpha, iters), float64_transport(scores.astype(np.float64),
                                                                                    alpha, iters),
                               rtol=RTOL, atol=ATOL)


def solve_iters(scores: np.ndarray, alpha: float, iters: int) -> np.ndarray:
    return log_optimal_transport(torch.from_numpy(scores)[None], torch.tensor(alpha), iters)[0].double().numpy()


def test_batch_entries_are_solved_independently():
    a, _ = hostile("random std 3")
    b, _ = hostile("random std 50")
    both = log_optimal_transport(torch.from_numpy(np.stack([a, b])), torch.tensor(1.0), 100).double().numpy()
    np.testing.assert_allclose(both[0], solve(a, 1.0), rtol=0, atol=0)
    np.testing.assert_allclose(both[1], solve(b, 1.0), rtol=0, atol=0)
