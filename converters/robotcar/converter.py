"""Oxford RobotCar traversal folder -> one MCAP drive file, streaming.

Each sensor is an iterator over its records in time order; a heap merges them, so memory holds one
pending record per sensor plus a small window of records being encoded on worker threads.
"""

from __future__ import annotations

import contextlib
import functools
import heapq
import itertools
import logging
import threading
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import vpr_mcap
from vpr_mcap.contract import METADATA_SOURCE
from vpr_mcap.errors import InputError
from vpr_mcap.geometry.se3 import invert
from vpr_mcap.io import codecs
from vpr_mcap.io.plugins import ConvertConfig, ConvertReport, Progress
from vpr_mcap.io.writer import McapWriter

from . import files
from .sensors import (
    ALL_SENSORS,
    CAMERAS,
    INS,
    INS_FILE,
    INS_FIX_TOPIC,
    INS_POSE_TOPIC,
    MAP,
    SCANS,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    VEHICLE,
    WORLD,
    CameraSpec,
    ScanSpec,
    frame_of_extrinsics,
    spec_of,
)

# under the library's logger, so the command line shows it as a warning line (cli_support routes "vpr_mcap.*")
log = logging.getLogger("vpr_mcap.converters.robotcar")

MAX_PENDING = 64  # records converted but not yet written (bounds memory while an image is encoded)
Output = list[tuple[str, Any, int]]  # (topic, message, log_time_ns) to write, in order


@dataclass
class BadInput:
    """Stop at the first bad record, or (``skip``) remember it and go on."""

    skip: bool
    skipped: list[str] = field(default_factory=list)

    def __call__(self, error: InputError) -> None:
        if not self.skip:
            raise error
        self.skipped.append(str(error))

    def good(self, items: Iterable[Any]) -> Iterator[Any]:
        """The items of a reader that yields errors in line, errors handled here."""
        for item in items:
            if isinstance(item, InputError):
                self(item)
            else:
                yield item


@dataclass
class CameraState:
    """Per-camera things learnt at the first image: the undistortion maps and the stored size."""

    spec: CameraSpec
    model: files.CameraModel
    maps: tuple[np.ndarray, np.ndarray] | None = None
    size: tuple[int, int] | None = None  # stored (width, height), after crop


def _ready(item: Future | Output | InputError) -> bool:
    return not isinstance(item, Future) or item.done()


class RobotCarConverter:
    """Converter plugin for Oxford RobotCar traversal folders (``vpr_mcap.converters`` entry point)."""

    name = "robotcar"

    def can_open(self, path: Path) -> bool:
        """A folder with a RobotCar timestamps file or ``gps/ins.csv``."""
        path = Path(path)
        return path.is_dir() and (
            any((path / s.timestamps).is_file() for s in (*CAMERAS.values(), *SCANS.values()))
            or (path / INS_FILE).is_file()
        )

    def convert(
        self, src: Path, writer: McapWriter, config: ConvertConfig, progress: Progress | None = None
    ) -> ConvertReport:
        """Stream every selected sensor of ``src`` into ``writer`` in log-time order."""
        return _Conversion(Path(src), writer, config, progress).run()


class _Conversion:
    """One run of the converter: selected sensors, their merged stream, and what was written."""

    def __init__(self, src: Path, writer: McapWriter, config: ConvertConfig, progress: Progress | None) -> None:
        if config.crop_bottom < 0:
            raise InputError(src, f"--crop-bottom must be >= 0, got {config.crop_bottom}")
        self.src, self.writer, self.config, self.progress = src, writer, config, progress
        self.bad = BadInput(config.skip_bad)
        self.report = ConvertReport(skipped=self.bad.skipped)
        self.extrinsics = self._read_all_extrinsics()
        self.sensors = self._select_sensors()
        self.cameras = {name: self._camera(CAMERAS[name]) for name in self.sensors if name in CAMERAS}
        self.T_ins_vehicle = invert(self.extrinsics[INS]) if INS in self.sensors else None
        self.map_origin: np.ndarray | None = None  # UTM (north, east, down) of ``map``, set at the first INS row
        self._warned_crop: set[str] = set()  # cameras warned of a crop of more than a third of their rows
        self._warned_lock = threading.Lock()  # images are read by a pool of threads

    # ------------------------------------------------------------------ set-up

    def _read_all_extrinsics(self) -> dict[str, np.ndarray]:
        folder = self.src / "extrinsics"
        if not folder.is_dir():
            return {}
        return {frame_of_extrinsics(p.stem): files.read_extrinsics(p) for p in sorted(folder.glob("*.txt"))}

    def _select_sensors(self) -> list[str]:
        requested = self.config.sensors
        if requested is not None:
            unknown = [s for s in requested if s not in ALL_SENSORS]
            if unknown:
                raise InputError(self.src, f"unknown sensor {unknown[0]!r} (known: {', '.join(ALL_SENSORS)})")
            wanted = list(dict.fromkeys(requested))
        else:
            wanted = [s for s in ALL_SENSORS if self._present(s)]
        chosen = []
        for name in wanted:
            try:
                self._check_sensor(name)
                chosen.append(name)
            except InputError as error:
                self.bad(error)
        if not chosen:
            raise InputError(self.src, "no sensor to convert (no RobotCar timestamps files or gps/ins.csv)")
        return chosen

    def _present(self, name: str) -> bool:
        if name == INS:
            return (self.src / INS_FILE).exists()
        spec = spec_of(name)
        return (self.src / spec.timestamps).exists() or (self.src / spec.folder).exists()

    def _check_sensor(self, name: str) -> None:
        """Raise unless the sensor's files and calibration needed to convert it are there."""
        if name == INS:
            if not (self.src / INS_FILE).is_file():
                raise InputError(self.src / INS_FILE, "missing INS file")
        else:
            spec = spec_of(name)
            if not (self.src / spec.timestamps).is_file():
                raise InputError(self.src / spec.timestamps, f"missing timestamps file for {name}")
            if not (self.src / spec.folder).is_dir():
                raise InputError(self.src / spec.folder, f"missing sensor folder for {name}")
        if name not in self.extrinsics:
            extrinsics = CAMERAS[name].extrinsics if name in CAMERAS else name
            raise InputError(self.src / "extrinsics" / f"{extrinsics}.txt", f"missing extrinsics for {name}")

    def _camera(self, spec: CameraSpec) -> CameraState:
        model = files.read_camera_model(self.src / "models", spec.model)
        if self.config.undistort and model.lut_path is None:
            raise InputError(self.src / "models" / f"{spec.model}_distortion_lut.bin", "missing: --undistort needs it")
        return CameraState(spec, model)

    # ------------------------------------------------------------------ streams

    def _stamps(self, timestamps: str) -> Iterator[files.Stamp]:
        return self.bad.good(files.read_timestamps(self.src / timestamps))

    def _streams(self) -> list[Iterator[tuple[int, int, Callable[[], Output]]]]:
        """One ``(timestamp_us, sensor order, job)`` iterator per sensor; a job makes its messages."""
        return [self._stream(order, name) for order, name in enumerate(self.sensors)]

    def _stream(self, order: int, name: str) -> Iterator[tuple[int, int, Callable[[], Output]]]:
        if name in CAMERAS:
            cam = self.cameras[name]
            for stamp in self._stamps(cam.spec.timestamps):
                yield stamp.timestamp_us, order, functools.partial(self._image, cam, stamp)
        elif name in SCANS:
            spec = SCANS[name]
            for stamp in self._stamps(spec.timestamps):
                yield stamp.timestamp_us, order, functools.partial(self._scan, spec, stamp)
        else:
            for row in self.bad.good(files.read_ins(self.src / INS_FILE)):
                yield row.timestamp_us, order, functools.partial(self._ins, row)

    def _window(self, merged: Iterator[tuple[int, int, Callable[[], Output]]]) -> Iterator[tuple[int, int, Callable]]:
        """Drop records outside ``[start_s, end_s)`` seconds after the first record."""
        first = next(merged, None)
        if first is None:
            return
        t0 = first[0]
        lo = t0 + round(self.config.start_s * 1e6) if self.config.start_s is not None else None
        hi = t0 + round(self.config.end_s * 1e6) if self.config.end_s is not None else None
        for item in itertools.chain([first], merged):
            if lo is not None and item[0] < lo:
                continue
            if hi is not None and item[0] >= hi:
                return
            yield item

    def _total(self) -> int:
        """Records to convert (timestamp and INS lines), for the progress bar."""
        total = 0
        for name in self.sensors:
            if name == INS:
                total += max(files.count_lines(self.src / INS_FILE) - 1, 0)
            else:
                total += files.count_lines(self.src / spec_of(name).timestamps)
        return total

    # ------------------------------------------------------------------ record -> messages

    def _image(self, cam: CameraState, stamp: files.Stamp) -> Output:
        spec, t_ns = cam.spec, stamp.timestamp_us * 1000
        path = self.src / spec.folder / f"{stamp.timestamp_us}.png"
        try:
            bgr = files.read_bayer_png(path, spec.pattern, bgr=True)  # encoders take BGR: one copy less
        except InputError as error:
            if stamp.chunk is not None and not path.is_file():
                error.message += f" (download chunk {stamp.chunk})"
            raise
        height, width = bgr.shape[:2]
        if self.config.undistort:
            if cam.maps is None:  # first image; the size is fixed from here on
                assert cam.model.lut_path is not None  # checked when the camera was set up
                cam.maps = files.read_undistort_maps(cam.model.lut_path, width, height)
            bgr = files.undistort(bgr, cam.maps)
        if self.config.crop_bottom:
            if self.config.crop_bottom >= height:
                raise InputError(path, f"--crop-bottom {self.config.crop_bottom} removes the whole {height}-row image")
            self._warn_of_a_deep_crop(spec.name, width, height)
            bgr = bgr[: height - self.config.crop_bottom]
        size = (bgr.shape[1], bgr.shape[0])
        if cam.size is not None and cam.size != size:
            raise InputError(path, f"image is {width}x{height}, earlier images of {spec.name} were different")
        cam.size = size
        image = codecs.encode_image(bgr, t_ns, spec.image_frame, self.config.lossless, bgr=True)
        info = codecs.calibration_msg(cam.model.K, size[0], size[1], t_ns, spec.image_frame)
        return [(spec.topic, image, t_ns), (spec.info_topic, info, t_ns)]

    def _warn_of_a_deep_crop(self, camera: str, width: int, height: int) -> None:
        """Once per camera: a crop of more than a third of the rows is a bonnet crop meant for another image size
        (160 rows is RobotCar's 1280x960 bonnet; the images kept 80 of 240 rows without a word)."""
        crop = self.config.crop_bottom
        if crop * 3 <= height:
            return
        with self._warned_lock:
            if camera in self._warned_crop:
                return
            self._warned_crop.add(camera)
        log.warning(f"{self.src}: --crop-bottom {crop} removes {crop} of the {height} rows of {camera}'s {width}x"
                    f"{height} images ({100 * crop / height:.0f} %, more than a third): 160 is RobotCar's bonnet at "
                    f"1280x960; at this size the same crop is {round(160 * height / 960)} rows")

    def _scan(self, spec: ScanSpec, stamp: files.Stamp) -> Output:
        t_ns = stamp.timestamp_us * 1000
        points = spec.points(spec.scan_file(self.src / spec.folder, stamp.timestamp_us))
        return [(spec.topic, codecs.pointcloud_from_array(points, spec.fields, t_ns, spec.name), t_ns)]

    def _ins(self, row: files.InsRow) -> Output:
        """Fix, vehicle pose and ``map -> vehicle`` of one row; the first row also fixes ``world -> map``."""
        t_ns = row.timestamp_us * 1000
        T_world_vehicle = row.T_world_ins @ self.T_ins_vehicle
        out: Output = []
        if self.map_origin is None:  # a local frame at the first fix: viewers hold poses in float32
            self.map_origin = np.round(T_world_vehicle[:3, 3])
            T_world_map = np.eye(4)
            T_world_map[:3, 3] = self.map_origin
            out.append((TF_STATIC_TOPIC, codecs.frame_transform(T_world_map, t_ns, WORLD, MAP), t_ns))
        T_map_vehicle = T_world_vehicle.copy()
        T_map_vehicle[:3, 3] -= self.map_origin  # float64 throughout: exact to nanometres
        pose = codecs.pose_in_frame(T_map_vehicle, t_ns, MAP)
        return out + [
            (INS_FIX_TOPIC, codecs.location_fix(row.latitude, row.longitude, row.altitude, t_ns, INS, row.good), t_ns),
            (INS_POSE_TOPIC, pose, t_ns),
            (TF_TOPIC, codecs.frame_transform_from_pose(pose.pose, t_ns, MAP, VEHICLE), t_ns),
        ]

    def _static_transforms(self, t_ns: int) -> Output:
        out = [
            (TF_STATIC_TOPIC, codecs.frame_transform(T, t_ns, VEHICLE, frame), t_ns)
            for frame, T in self.extrinsics.items()
        ]
        for cam in self.cameras.values():
            tf = codecs.frame_transform(cam.model.G_camera_image, t_ns, cam.spec.name, cam.spec.image_frame)
            out.append((TF_STATIC_TOPIC, tf, t_ns))
        return out

    # ------------------------------------------------------------------ run

    def _write(self, output: Output) -> None:
        for topic, message, t_ns in output:
            self.writer.write(topic, message, t_ns)
            self.report.count(topic, t_ns)

    def _result(self, pending: Future | Output | InputError) -> None:
        try:
            output = pending.result() if isinstance(pending, Future) else pending
            if isinstance(output, InputError):
                raise output
            self._write(output)
        except InputError as error:
            self.bad(error)

    @staticmethod
    def _inline(job: Callable[[], Output]) -> Output | InputError:
        """Run a cheap job now; its error is kept in line so it is reported in time order."""
        try:
            return job()
        except InputError as error:
            return error

    def run(self) -> ConvertReport:
        """Merge; decode images on worker threads, everything else inline, in order; write; metadata."""
        total, done = self._total(), 0
        merged = self._window(heapq.merge(*self._streams(), key=lambda item: (item[0], item[1])))
        workers = self.config.worker_count()
        pending: deque[Future | Output | InputError] = deque()
        in_flight = 0  # image jobs queued on the pool
        with ThreadPoolExecutor(max_workers=workers) if workers > 1 else contextlib.nullcontext() as pool:
            try:
                for t_us, _order, job in merged:
                    if self.report.start_ns is None and not pending:
                        self._write(self._static_transforms(t_us * 1000))
                    heavy = pool is not None and job.func == self._image
                    pending.append(pool.submit(job) if heavy and pool is not None else self._inline(job))
                    in_flight += heavy
                    # write what is ready; block on the oldest job only when too much is queued
                    while pending and (
                        _ready(pending[0]) or in_flight > 2 * workers or len(pending) > MAX_PENDING
                    ):
                        in_flight -= isinstance(pending[0], Future)
                        self._result(pending.popleft())
                        done += 1
                        self._progress(done, total)
                while pending:
                    self._result(pending.popleft())
                    done += 1
                    self._progress(done, total)
            finally:
                for item in pending:
                    if isinstance(item, Future):
                        item.cancel()
        if self.report.start_ns is None:
            raise InputError(self.src, "no records to convert (is the --start/--end window empty?)")
        self.writer.add_metadata(METADATA_SOURCE, self._metadata())
        self._progress(total, total)
        return self.report

    def _progress(self, done: int, total: int) -> None:
        if self.progress is not None:
            self.progress(min(done, total), total)

    def _metadata(self) -> dict[str, str]:
        camera = next(iter(self.cameras.values()), None)
        width, height = camera.size if camera is not None and camera.size else (0, 0)
        return {
            "traversal": self.src.resolve().name,
            "converter": RobotCarConverter.name,
            "converter_version": vpr_mcap.__version__,
            "camera": camera.spec.name if camera is not None else "",
            "image_width": str(width),
            "image_height": str(height),
            "bonnet_rows_cropped": str(self.config.crop_bottom),
            "undistorted": str(self.config.undistort).lower(),
            "lossless": str(self.config.lossless).lower(),
            "sensors": ",".join(self.sensors),
            "skipped": str(len(self.bad.skipped)),
            "map_origin_ned": ",".join(f"{v:.0f}" for v in self.map_origin) if self.map_origin is not None else "",
        }
