"""The public API: verify one loop-closure candidate from code (docs/api.md).

>>> from vpr_mcap import Frame, Verifier
>>> verifier = Verifier.load("models/", method="aliked-lightglue+icp+yolo+ransac")
>>> verdict = verifier.verify(Frame(rgb_q, K, points=points_q), Frame(rgb_r, K, points=points_r))

:class:`Frame` (pixels, intrinsics, optical-frame points or a depth image; or a drive's frame by log time),
:class:`Verifier` (``load``, ``verify``, ``verify_many``) and :class:`Verdict` (decision, probability, the
features the model read, the relative pose from matched ICP, the matches); errors are
:class:`~vpr_mcap.errors.InputError` (a frame's own: its subclass :class:`~vpr_mcap.errors.FrameError`).
"""

from vpr_mcap.api.frame import Frame, camera_frames_at
from vpr_mcap.api.verifier import Verdict, Verifier, VerifyConfig

__all__ = ["Frame", "Verdict", "Verifier", "VerifyConfig", "camera_frames_at"]
