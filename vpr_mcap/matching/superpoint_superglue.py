"""The paper's matcher: SuperPoint features + SuperGlue (outdoor) with the authors' weights.

Weights are looked up in ``weights_dir`` (option), else ``$VPR_MCAP_WEIGHTS``, else
``~/.cache/vpr-mcap/weights``; missing files are downloaded from the authors' public repository
on first use when online, and offline a one-line :class:`OfflineError` says where to put them.
"""

from __future__ import annotations

import os
import urllib.request
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from vpr_mcap.errors import OfflineError
from vpr_mcap.io.atomic import atomic_output
from vpr_mcap.matching.base import Features, Matches, file_fingerprint, options_key, to_gray_float
from vpr_mcap.matching.superglue import SuperGlue, SuperGlueConfig
from vpr_mcap.matching.superpoint import SuperPoint, SuperPointConfig

WEIGHTS_ENV = "VPR_MCAP_WEIGHTS"
WEIGHT_FILES = ("superpoint_v1.pth", "superglue_outdoor.pth")
WEIGHTS_URL = "https://github.com/magicleap/SuperGluePretrainedNetwork/raw/master/models/weights/{}"


def weights_directory(weights_dir: str | Path | None = None) -> Path:
    """The option, else ``$VPR_MCAP_WEIGHTS``, else ``~/.cache/vpr-mcap/weights``."""
    if weights_dir is not None:
        return Path(weights_dir).expanduser()
    if os.environ.get(WEIGHTS_ENV):
        return Path(os.environ[WEIGHTS_ENV]).expanduser()
    return Path.home() / ".cache" / "vpr-mcap" / "weights"


def weights_present(weights_dir: str | Path | None = None) -> bool:
    """True when both official checkpoints are already on disk (never downloads)."""
    root = weights_directory(weights_dir)
    return all((root / name).is_file() for name in WEIGHT_FILES)


def fetch_weights(name: str, weights_dir: str | Path | None = None, download: bool = True) -> Path:
    """Path of checkpoint ``name``, downloading it into the weights directory if missing."""
    root = weights_directory(weights_dir)
    path = root / name
    if path.is_file():
        return path
    url = WEIGHTS_URL.format(name)
    hint = f"put {' and '.join(WEIGHT_FILES)} in {root} (or set {WEIGHTS_ENV}); source: {url}"
    if not download:
        raise OfflineError(f"SuperPoint/SuperGlue weights {name} not found: {hint}")
    try:
        with urllib.request.urlopen(url, timeout=30) as response, atomic_output(path) as (_, handle):
            handle.write(response.read())
    except OSError as exc:
        raise OfflineError(f"cannot download {name} ({exc.__class__.__name__}): {hint}") from None
    return path


def load_checkpoint(module: torch.nn.Module, path: Path) -> torch.nn.Module:
    """Load a state dict with ``strict=True`` and switch to eval mode."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    module.load_state_dict(state, strict=True)
    return module.eval()


@dataclass
class SuperPointSuperGlueConfig:
    superpoint: SuperPointConfig = field(default_factory=SuperPointConfig)
    superglue: SuperGlueConfig = field(default_factory=SuperGlueConfig)


class SuperPointSuperGlue:
    """SuperPoint extraction (per frame) and SuperGlue matching (per pair), CPU or CUDA."""

    name = "superpoint-superglue"
    version = "2"  # 2: the authors' descriptor sampling and uint8 gray input (features changed)

    def __init__(
        self,
        weights_dir: str | Path | None = None,
        download: bool = True,
        device: str = "cpu",
        random_weights: bool = False,
        **options: object,
    ) -> None:
        sp_opts = {k: v for k, v in options.items() if k in SuperPointConfig.__dataclass_fields__}
        sg_opts = {k: v for k, v in options.items() if k in SuperGlueConfig.__dataclass_fields__}
        unknown = set(options) - set(sp_opts) - set(sg_opts)
        if unknown:
            raise TypeError(f"unknown superpoint-superglue options: {sorted(unknown)}")
        self.config = SuperPointSuperGlueConfig(SuperPointConfig(**sp_opts), SuperGlueConfig(**sg_opts))  # type: ignore[arg-type]
        self.device = torch.device(device)
        self.superpoint = SuperPoint(self.config.superpoint)
        self.superglue = SuperGlue(self.config.superglue)
        self.weights = "random" if random_weights else "official"
        if not random_weights:
            sp_path = fetch_weights(WEIGHT_FILES[0], weights_dir, download)
            sg_path = fetch_weights(WEIGHT_FILES[1], weights_dir, download)
            load_checkpoint(self.superpoint, sp_path)
            load_checkpoint(self.superglue, sg_path)
            self.weights = f"{file_fingerprint(sp_path)}+{file_fingerprint(sg_path)}"
        else:  # random initialisation: for tests and timing only, never for results
            self.superpoint.eval()
            self.superglue.eval()
        self.superpoint.to(self.device)
        self.superglue.to(self.device)

    def config_key(self) -> str:
        return options_key(self.name, self.version, {**asdict(self.config), "weights": self.weights})

    def extract(self, image_rgb: np.ndarray) -> Features:
        gray = to_gray_float(image_rgb)
        tensor = torch.from_numpy(gray)[None, None].to(self.device)
        out = self.superpoint(tensor)
        return Features(
            out["keypoints"].cpu().numpy(),
            out["descriptors"].cpu().numpy(),
            out["scores"].cpu().numpy(),
            (gray.shape[1], gray.shape[0]),
        )

    def match(self, a: Features, b: Features) -> Matches:
        if len(a) == 0 or len(b) == 0:
            return Matches(np.zeros((0, 2)), np.zeros(0))
        out = self.superglue(self._tensors(a), self._tensors(b))
        return Matches(out["matches"].cpu().numpy(), out["scores"].cpu().numpy())

    def _tensors(self, f: Features) -> dict:
        return {
            "keypoints": torch.from_numpy(f.keypoints).to(self.device),
            "scores": torch.from_numpy(f.scores).to(self.device),
            "descriptors": torch.from_numpy(f.descriptors).to(self.device),
            "image_size": f.image_size,
        }
