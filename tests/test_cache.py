"""Frame-cache entries are verified (checksum, identity, schema) before use; a bad one is recomputed once,
with one warning naming it (issue 9 item 5)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from vpr_mcap.matching import FrameCache
from vpr_mcap.matching.pipeline import check_frame_arrays

DRIVE, T, KEY = "drive-0123", 1_000_000_007, "sift-1-abc+none+crop0+maxNone"


def frame_arrays(n: int = 5, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {"keypoints": rng.uniform(0, 100, (n, 2)).astype(np.float32),
            "descriptors": rng.normal(size=(n, 8)).astype(np.float32),
            "scores": rng.uniform(size=n).astype(np.float32), "image_size": np.array([320, 240]),
            "det_boxes": np.zeros((1, 4), np.float32), "det_class_ids": np.array([2]),
            "det_scores": np.array([0.9], np.float32)}


class Counted:
    """compute() for get_or_compute that counts its calls."""

    def __init__(self, arrays):
        self.arrays, self.calls = arrays, 0

    def __call__(self):
        self.calls += 1
        return self.arrays


def stored(cache: FrameCache) -> dict[str, np.ndarray]:
    with np.load(cache.path(DRIVE, T, KEY)) as data:
        return {k: data[k] for k in data.files}


def damage_truncated(cache):
    p = cache.path(DRIVE, T, KEY)
    p.write_bytes(p.read_bytes()[:200])


def damage_not_a_zip(cache):
    cache.path(DRIVE, T, KEY).write_bytes(b"\x00" * 64)


def damage_wrong_keys(cache):
    np.savez(cache.path(DRIVE, T, KEY), foo=np.zeros(3))


def damage_values_edited(cache):  # a valid npz whose arrays no longer match the stored checksum
    arrays = stored(cache)
    arrays["keypoints"] = arrays["keypoints"] * 3
    np.savez(cache.path(DRIVE, T, KEY), **arrays)


def damage_other_entry(cache):  # another frame's entry copied over this one (identity differs)
    other = FrameCache(cache.root)
    other.put(DRIVE, T + 1, KEY, frame_arrays(seed=9))
    cache.path(DRIVE, T, KEY).write_bytes(other.path(DRIVE, T + 1, KEY).read_bytes())


def damage_zip_bitflip(cache):
    p = cache.path(DRIVE, T, KEY)
    data = bytearray(p.read_bytes())
    data[len(data) // 3] ^= 0x20
    p.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", [damage_truncated, damage_not_a_zip, damage_wrong_keys, damage_values_edited,
                                    damage_other_entry, damage_zip_bitflip])
def test_bad_entry_is_recomputed_once_with_one_warning(tmp_path, caplog, damage):
    cache = FrameCache(tmp_path)
    good = frame_arrays()
    cache.put(DRIVE, T, KEY, good)
    damage(cache)
    compute = Counted(good)
    with caplog.at_level(logging.WARNING, logger="vpr_mcap"):
        got = cache.get_or_compute(DRIVE, T, KEY, compute, check_frame_arrays)
    warnings = [r.getMessage() for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(warnings) == 1 and str(cache.path(DRIVE, T, KEY)) in warnings[0] and "recomputing" in warnings[0]
    assert compute.calls == 1 and cache.stats.bad == 1
    assert all(np.array_equal(got[k], good[k]) for k in good)
    caplog.clear()
    again = FrameCache(tmp_path).get(DRIVE, T, KEY, check_frame_arrays)  # rewritten: sound from now on
    assert again is not None and not caplog.records
    assert all(np.array_equal(again[k], good[k]) for k in good)


def test_entry_that_fails_the_schema_is_recomputed(tmp_path, caplog):
    cache = FrameCache(tmp_path)
    wrong = frame_arrays()
    wrong["descriptors"] = wrong["descriptors"][:3]  # 5 keypoints, 3 descriptors: a checksummed but wrong entry
    cache.put(DRIVE, T, KEY, wrong)
    compute = Counted(frame_arrays())
    with caplog.at_level(logging.WARNING, logger="vpr_mcap"):
        cache.get_or_compute(DRIVE, T, KEY, compute, check_frame_arrays)
    assert compute.calls == 1 and "5 keypoints but descriptors of shape (3, 8)" in caplog.records[0].getMessage()


def test_sound_entry_is_a_hit_and_returns_exactly_what_was_stored(tmp_path):
    cache = FrameCache(tmp_path)
    good = frame_arrays()
    cache.put(DRIVE, T, KEY, good)
    compute = Counted(good)
    got = FrameCache(tmp_path).get_or_compute(DRIVE, T, KEY, compute, check_frame_arrays)
    assert compute.calls == 0 and set(got) == set(good)
    assert all(got[k].dtype == good[k].dtype and np.array_equal(got[k], good[k]) for k in good)
