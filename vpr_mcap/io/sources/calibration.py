"""Camera calibrations of any dialect -> :class:`~vpr_mcap.io.sources.records.Calibration`, and the one check of
whether a calibration can describe a pinhole camera (:func:`intrinsics`, the rules of
:func:`vpr_mcap.io.codecs.pinhole_intrinsics`, which the project's own files have always been read with)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from vpr_mcap.errors import UnusableMessage
from vpr_mcap.io.codecs import pinhole_intrinsics
from vpr_mcap.io.sources.records import Calibration


def calibration(stamp_ns: int | None, frame_id: str, width: int, height: int, K: Sequence[float],
                D: Sequence[float], distortion_model: str, R: Sequence[float] = (),
                P: Sequence[float] = ()) -> Calibration:
    """The record of a calibration message's values (row-major K, R, P as stored). K is kept as given: (3, 3) when
    it has 9 values, else flat, for :func:`intrinsics` to refuse; an empty R is the identity, an empty P zeros; an
    R or P of another length is an :class:`~vpr_mcap.errors.UnusableMessage`."""
    k = np.array(K, dtype=float).ravel()  # copies: the record owns its arrays (a decoder's may view the message)
    return Calibration(stamp_ns=stamp_ns, frame_id=frame_id, width=int(width), height=int(height),
                       K=k.reshape(3, 3) if k.size == 9 else k, D=np.array(D, dtype=float).ravel(),
                       distortion_model=str(distortion_model), R=_matrix("R", R, (3, 3), np.eye(3)),
                       P=_matrix("P", P, (3, 4), np.zeros((3, 4))))


def intrinsics(calib: Calibration) -> tuple[np.ndarray, int, int]:
    """``(K 3x3, width, height)`` of a calibration; a ``ValueError`` saying why it cannot describe a pinhole camera
    (K not 9 values, a size of 0, a non-finite entry, a focal length or principal point that is not positive, a
    last row other than ``0 0 1``): the caller refuses the run, as it does for the project's own files."""
    return pinhole_intrinsics(calib.K, calib.width, calib.height)


def _matrix(name: str, values: Sequence[float], shape: tuple[int, int], empty: np.ndarray) -> np.ndarray:
    array = np.array(values, dtype=float).ravel()
    if array.size == 0:
        return empty
    if array.size != shape[0] * shape[1]:
        raise UnusableMessage(f"calibration {name} has {array.size} values, expected {shape[0] * shape[1]}")
    return array.reshape(shape)
