"""One call per loop-closure candidate: :class:`Verifier` loads the method and the model once, and
:meth:`Verifier.verify` turns two :class:`~vpr_mcap.api.frame.Frame` s into a :class:`Verdict`.

The work is ``annotate``'s own, through the same functions: a frame is prepared by
:meth:`FramePass.prepare_pixels <vpr_mcap.annotate.frames.FramePass.prepare_pixels>` (bonnet crop, features and
boxes, a 3-D point per keypoint) and a pair by :func:`~vpr_mcap.annotate.verify.verify_pair` (match, dynamic
filter, RANSAC, matched ICP after each filter, the pair's features, the model's score, probability and decision).
So a verdict holds the numbers ``annotate`` writes on ``/vpr/pair_features`` for the same two frames.

Prepared frames are kept in an in-memory LRU keyed by frame id (``frame_cache_size``; a reference frame seen
before is not extracted again) and, with ``cache_dir``, in the on-disk frame cache ``annotate`` uses (same
keys: a frame of a drive annotated before is read, not computed). One verifier may be called from several
threads at once; :meth:`Verifier.verify_many` runs pairs on every core.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import math
import threading
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vpr_mcap.annotate.candidates import LabelledPair
from vpr_mcap.annotate.executors import available_cores, restore_threads, threads_for_jobs
from vpr_mcap.annotate.frames import Drive, FramePass, PreparedFrame
from vpr_mcap.annotate.methods import lane_models
from vpr_mcap.annotate.verify import VerifiedPair, verify_pair
from vpr_mcap.annotate.worker import concurrent_stage
from vpr_mcap.api.frame import Frame
from vpr_mcap.config import check, setting
from vpr_mcap.contract import FATE_KEPT, FATE_NO_DEPTH, STAGE_METHOD_SUFFIX, STAGE_RANSAC
from vpr_mcap.errors import FrameError, InputError, UnusableMessage
from vpr_mcap.geometry.depth import DepthConfig
from vpr_mcap.geometry.se3 import invert
from vpr_mcap.io.sources.roles import check_roles
from vpr_mcap.io.sync import SyncConfig
from vpr_mcap.matching import FrameCache, FrameMatchingStage, MatchingConfig
from vpr_mcap.matching.cache import Arrays
from vpr_mcap.matching.cores import CoreShare
from vpr_mcap.matching.pipeline import announce
from vpr_mcap.verifier import Verifier as Model
from vpr_mcap.verifier import load_models, load_verifier, pair_rows

__all__ = ["Verdict", "VerifyConfig", "Verifier"]


@dataclass
class VerifyConfig:
    """What a verdict depends on besides the model: the matching (its method follows the model's unless set), the
    depth lookup, how a frame read from a drive gets its LiDAR submap, and the frame caches."""

    matching: MatchingConfig = field(default_factory=MatchingConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    sync: SyncConfig = field(default_factory=SyncConfig)  # Frame.from_mcap's default, and the depth cache key
    # role -> topic of a drive's frames where a role has several topics (--topic ROLE=TOPIC, docs/sources.md)
    topics: dict[str, str] = setting(default_factory=dict, check=check_roles,
                                     help="the topic of a role where a drive has several (image, lidar, ...)")
    frame_cache_size: int = setting(64, ge=0, help="prepared frames kept in memory (LRU by frame id)")
    cache_dir: Path | None = setting(None, local=True, help="also keep prepared frames in this on-disk frame cache "
                                     "(annotate's layout and keys)")

    def __post_init__(self) -> None:
        check(self)

    @classmethod
    def of_annotate(cls, config: Any, **fields: Any) -> VerifyConfig:
        """The parts of an :class:`~vpr_mcap.annotate.config.AnnotateConfig` a verdict depends on (a recorded
        run's, to verify one of its pairs as it did)."""
        return cls(matching=config.matching, depth=config.depth, sync=config.sync, topics=dict(config.topics),
                   **fields)


def _row_stage(variant: str, method: str) -> str:
    """The stage whose ICP a method variant's row reads (``sift+icp`` -> ``matches``; plain ``sift``: the last)."""
    by_suffix = {suffix: stage for stage, suffix in STAGE_METHOD_SUFFIX.items()}
    return by_suffix.get(variant.removeprefix(method), STAGE_RANSAC)


def base_method(variant: str) -> str:
    """The matcher of a model's method variant: ``aliked-lightglue+icp+yolo+ransac`` -> ``aliked-lightglue``."""
    for suffix in sorted(STAGE_METHOD_SUFFIX.values(), key=len, reverse=True):
        if variant.endswith(suffix):
            return variant[: -len(suffix)]
    return variant


@dataclass(frozen=True)
class Verdict:
    """The answer for one candidate: the model's decision and the evidence it read.

    ``decision`` accept / reject / undecided (None: the model has no threshold); ``probability`` calibrated
    P(same place) (NaN: no calibration); ``score`` the model's raw score; ``method`` the method variant the model
    scored; ``features`` that variant's row (the columns of docs/learn.md: ``n_matches``, ``n_points_3d``,
    ``sum_euler_deg``, ``norm_t_m``, ``icp_rmse_m``, ``icp_status``, the per-stage counts, ...; ICP columns None
    where ICP did not run). ``T_reference_query`` (4, 4): the query camera's optical frame in the reference
    camera's, from matched ICP on that variant's matches (``p_reference = T @ p_query``; None where ICP did not
    run): the constraint a pose graph adds. Every match with its pixels in each image and its fate
    (``dynamic``, ``ransac``, ``no_depth`` or ``kept``: used by ICP); ``pair_features``: the ``vpr.PairFeatures``
    message ``annotate`` writes for this pair."""

    decision: str | None
    probability: float
    score: float
    method: str
    features: dict[str, Any]
    T_reference_query: np.ndarray | None
    query_px: np.ndarray  # (M, 2) every match in the query image's pixels
    reference_px: np.ndarray  # (M, 2) in the reference image's
    fates: np.ndarray  # (M,) str
    pair_features: Any = field(repr=False)

    @property
    def accepted(self) -> bool | None:
        """Whether the model accepts the pair as a loop closure (None: the model has no threshold)."""
        return None if self.decision is None else self.decision == "accept"

    @property
    def icp_status(self) -> str:
        """``ok``, or why matched ICP did not run (``too_few_pairs``, ``degenerate``)."""
        return str(self.features.get("icp_status") or "")

    def _float(self, column: str) -> float:
        value = self.features.get(column)
        return math.nan if value is None else float(value)

    @property
    def sum_euler_deg(self) -> float:
        """Sum of the absolute roll, pitch, yaw of the ICP rotation (degrees; NaN where ICP did not run)."""
        return self._float("sum_euler_deg")

    @property
    def norm_t_m(self) -> float:
        """Length of the ICP translation (metres; NaN where ICP did not run)."""
        return self._float("norm_t_m")

    @property
    def counts(self) -> dict[str, int]:
        """Matches after each stage (``raw``, ``dynamic``, ``ransac``), those the variant counts (``n_matches``)
        and those with a 3-D point at both ends that ICP used (``with_depth``)."""
        f = self.features
        return {"raw": int(f["n_matches_raw"]), "dynamic": int(f["n_matches_dynamic"]),
                "ransac": int(f["n_matches_ransac"]), "n_matches": int(f["n_matches"]),
                "with_depth": int(f.get("n_points_3d") or 0)}

    @property
    def kept(self) -> tuple[np.ndarray, np.ndarray]:
        """(K, 2) query and (K, 2) reference pixels of the matches that survived every filter (with depth or not)."""
        keep = (self.fates == FATE_KEPT) | (self.fates == FATE_NO_DEPTH)
        return self.query_px[keep], self.reference_px[keep]

    def line(self) -> str:
        """The verdict in one line, for people."""
        c = self.counts
        icp = (f"ICP ok: Sum(Euler) {self.sum_euler_deg:.2f} deg, Norm(t) {self.norm_t_m:.2f} m"
               if self.icp_status == "ok" else f"ICP {self.icp_status or 'not run'}")
        p = "" if math.isnan(self.probability) else f" p={self.probability:.3f}"
        return (f"{self.decision or 'scored'}{p} score {self.score:.3f} ({self.method}: {c['raw']} matches, "
                f"{c['dynamic']} after the dynamic filter, {c['ransac']} after RANSAC, {c['with_depth']} with depth; "
                f"{icp})")

    def as_dict(self) -> dict[str, Any]:
        """The verdict as JSON values: decision, probability, score, features, the pose and the kept matches."""
        def number(x: float) -> float | None:
            return None if math.isnan(x) else float(x)

        q, r = self.kept
        return {"decision": self.decision, "accepted": self.accepted, "probability": number(self.probability),
                "score": number(self.score), "method": self.method, "features": self.features, "counts": self.counts,
                "T_reference_query": None if self.T_reference_query is None else self.T_reference_query.tolist(),
                "kept_matches": np.round(np.hstack([q, r]), 2).tolist()}

    @classmethod
    def of(cls, verified: VerifiedPair, query: PreparedFrame, reference: PreparedFrame, model: Model,
           method: str, G_query: np.ndarray, G_reference: np.ndarray) -> Verdict:
        """The verdict of one pair-pass result (``method``: the stage's matcher; ``G_*``: each frame's
        ``G_camera_image``, to give the pose in the optical frames)."""
        msg = verified.features
        row = next(r for r in pair_rows(msg) if r["method"] == model.method)
        stage = next(s for s in msg.stages if s.stage == _row_stage(model.method, method))
        T = None
        if stage.icp_ok:
            T_camera = np.eye(4)
            T_camera[:3, :3] = np.reshape(stage.rotation, (3, 3))
            T_camera[:3, 3] = stage.translation
            T = invert(G_reference) @ T_camera @ G_query
        features = {k: v for k, v in row.items() if k not in ("pair_list", "pair_index", "label", "distance_m",
                                                               "source", "score", "probability", "accepted",
                                                               "decision")}
        return cls(decision=msg.decision or None, probability=float(msg.probability), score=float(msg.score),
                   method=model.method, features=features, T_reference_query=T,
                   query_px=query.result.to_original(verified.match.pts_a),
                   reference_px=reference.result.to_original(verified.match.pts_b),
                   fates=np.asarray(verified.fates), pair_features=msg)


class _NoStore(FrameCache):
    """The stage's cache when frames are kept only in the verifier's own LRU: nothing is stored (an in-memory
    FrameCache keeps every entry for ever, which a long-running process cannot afford)."""

    def get(self, drive_id: str, timestamp_ns: int, key: str, check: Any = None) -> Arrays | None:
        return None

    def put(self, drive_id: str, timestamp_ns: int, key: str, arrays: Arrays) -> None:
        return None


class FrameLRU:
    """Prepared frames by key, the ``size`` most recently used; thread-safe, and a frame asked for by several
    threads at once is prepared once (the others wait for it)."""

    def __init__(self, size: int) -> None:
        self.size = int(size)
        self.hits = self.misses = 0
        self._frames: collections.OrderedDict[Any, PreparedFrame] = collections.OrderedDict()
        self._pending: dict[Any, concurrent.futures.Future[PreparedFrame]] = {}
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._frames)

    def get(self, key: Any, prepare: Callable[[], PreparedFrame]) -> PreparedFrame:
        """The frame of ``key``, from the cache or ``prepare()`` (what it raises is raised to every waiter)."""
        with self._lock:
            if key in self._frames:
                self._frames.move_to_end(key)
                self.hits += 1
                return self._frames[key]
            pending = self._pending.get(key)
            if pending is None:
                self._pending[key] = mine = concurrent.futures.Future()
                self.misses += 1
        if pending is not None:
            return pending.result()
        try:
            frame = prepare()
        except BaseException as exc:
            with self._lock:
                del self._pending[key]
            mine.set_exception(exc)
            raise
        with self._lock:
            del self._pending[key]
            if self.size > 0:
                self._frames[key] = frame
                while len(self._frames) > self.size:
                    self._frames.popitem(last=False)
        mine.set_result(frame)
        return frame

    def clear(self) -> None:
        with self._lock:
            self._frames.clear()


def choose_model(model: str | Path | Model, method: str | None) -> tuple[Model, Path | None]:
    """The model to score with: a loaded one, a model JSON, or from a folder of ``vpr-mcap train -o FOLDER`` the
    one of ``method`` (a method variant such as ``sift+icp``; needed when the folder holds several)."""
    if isinstance(model, Model):
        if method is not None and method not in (model.method, model.name):
            raise InputError("model", f"is for method {model.method!r}, not {method!r}")
        return model, None
    path = Path(model)
    if not path.is_dir():
        loaded = load_verifier(path)
        if method is not None and method not in (loaded.method, loaded.name):
            raise InputError(path, f"is a model of method {loaded.method!r}, not {method!r}")
        return loaded, path
    models = load_models([path])
    chosen = [(m, f) for m, f in models.values() if method is None or method in (m.method, m.name)]
    if len(chosen) != 1:
        listed = ", ".join(sorted(m.method for m, _ in models.values()))
        what = "several models: give method=" if method is None else f"no model of method {method!r}: one of "
        raise InputError(path, f"{what}{listed}")
    return chosen[0]


class Verifier:
    """A method and a verifier model, loaded once, answering loop-closure candidates (:meth:`verify`); safe to
    call from several threads. Build it with :meth:`load`."""

    def __init__(self, model: Model, config: VerifyConfig, stage: FrameMatchingStage) -> None:
        self.model, self.config = model, config
        self.stage = concurrent_stage(stage)  # its plugins shared by threads (each not thread-safe one locked)
        self.frames = FramePass(self.stage, config.sync, config.depth)
        self.cache = FrameLRU(config.frame_cache_size)

    @classmethod
    def load(cls, model: str | Path | Model, method: str | None = None, device: str | None = None,
             precision: str | None = None, config: VerifyConfig | None = None) -> Verifier:
        """Load the model (a JSON of ``vpr-mcap train``, or from its folder the one of ``method``) and the networks
        of the method it was trained for, once. ``device`` (auto, cpu, cuda) and ``precision`` (fp32, bf16, auto)
        override ``config.matching``'s; ``config`` (:class:`VerifyConfig`) sets the rest. An
        :class:`~vpr_mcap.errors.InputError` naming what cannot be used."""
        chosen, path = choose_model(model, method)
        where = path or "model"
        config = config or VerifyConfig()
        given = {k: v for k, v in (("device", device), ("precision", precision)) if v is not None}
        matching = dataclasses.replace(config.matching, **given)  # checked: a bad value is a ConfigError
        if matching.matcher == "auto" and matching.extractor is None:
            matching = dataclasses.replace(matching, matcher=base_method(chosen.method))
        if chosen.inputs[1:]:
            raise InputError(where, f"model reads the features of other matchers ({', '.join(chosen.inputs[1:])}): "
                                    "a verifier scores one matcher's pairs; score those with 'vpr-mcap evaluate'")
        cache = FrameCache(config.cache_dir) if config.cache_dir is not None else _NoStore()
        try:
            stage = FrameMatchingStage(matching, cache)
            lane_models(chosen, [stage.method.name])
        except ValueError as exc:  # an unknown matcher or detector, bad options, a model of another method
            raise InputError(where, str(exc)) from None
        announce(stage)
        return cls(chosen, dataclasses.replace(config, matching=matching), stage)

    @property
    def method(self) -> str:
        """The method variant the model scores (``aliked-lightglue+icp+yolo+ransac``)."""
        return self.model.method

    def verify(self, query: Frame, reference: Frame) -> Verdict:
        """The verdict on ``query`` and ``reference`` being the same place (each frame prepared once: later calls
        with a frame of the same id read it from the cache)."""
        for name, frame in (("query", query), ("reference", reference)):
            if not isinstance(frame, Frame):
                raise TypeError(f"{name} must be a vpr_mcap.Frame, not {type(frame).__name__}")
        q, r = self.prepared(query), self.prepared(reference)
        pair = LabelledPair(q.timestamp_ns, r.timestamp_ns, -1, math.nan)
        verified = verify_pair(self.stage, q, r, pair, 0, self.model)
        return Verdict.of(verified, q, r, self.model, self.stage.method.name, query.G_camera_image,
                          reference.G_camera_image)

    def verify_many(self, pairs: Iterable[tuple[Frame, Frame]], workers: int | None = None) -> Iterator[Verdict]:
        """The verdicts of ``pairs`` (query, reference), in order, computed on ``workers`` threads (default: one
        per core) with torch and OpenCV at one thread each while it runs, as ``annotate``'s threads executor
        does (torch methods then give floats that may differ from :meth:`verify`'s in the last bits). An
        iterator holding at most two pairs per worker in flight: consume it, or close it, to end the pool."""
        workers = int(workers or available_cores())
        if workers <= 1:
            yield from (self.verify(q, r) for q, r in pairs)
            return
        share = CoreShare(workers, floor=1)

        def job(q: Frame, r: Frame) -> Verdict:
            with share.job():
                return self.verify(q, r)

        before = threads_for_jobs(1)
        pool = concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="vpr-mcap-verify")
        try:
            window: collections.deque[concurrent.futures.Future[Verdict]] = collections.deque()
            for q, r in pairs:
                window.append(pool.submit(job, q, r))
                if len(window) >= 2 * workers:
                    yield window.popleft().result()
            while window:
                yield window.popleft().result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
            restore_threads(before)

    def prepared(self, frame: Frame) -> PreparedFrame:
        """``frame``'s features, boxes and 3-D points, from the cache or computed now (a FrameError for an image
        too small once its bonnet rows are cut)."""
        drive = frame.drive or Drive(Path(f"frame {frame.id}"), frame.id, frame.id, {})
        rows = frame.bonnet_rows
        if rows is None:  # a drive's frame: as annotate crops it
            rows = self.frames.bonnet_rows(drive, frame.image_size[1])

        def prepare() -> PreparedFrame:
            try:
                return self.frames.prepare_pixels(drive, frame.timestamp_ns, frame.image, frame.K,
                                                  frame.G_camera_image, lambda: frame.points_camera, rows,
                                                  sync=frame.sync, lens=frame.lens)
            except UnusableMessage as exc:
                raise FrameError(f"frame {frame.id!r}", str(exc)) from None

        return self.cache.get((frame.id, rows), prepare)

    def cache_info(self) -> dict[str, int]:
        """The in-memory frame cache: hits, misses (frames prepared), frames held and its size."""
        return {"hits": self.cache.hits, "misses": self.cache.misses, "frames": len(self.cache),
                "size": self.cache.size}

    def forget(self) -> None:
        """Empty the in-memory frame cache (the on-disk one keeps its entries)."""
        self.cache.clear()
