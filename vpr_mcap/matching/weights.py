"""Where model weights live, the one lookup every extractor, matcher and detector uses.

A weights file is found in the plugin's ``weights_dir`` option, else ``$VPR_MCAP_WEIGHTS``, else
``~/.cache/vpr-mcap/weights``. A file that is absent is downloaded there on first use when the plugin names
a URL and downloading is allowed; otherwise a one-line :class:`OfflineError` says where to put it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import torch

from vpr_mcap.config import part_of, setting
from vpr_mcap.environment import environment
from vpr_mcap.errors import OfflineError
from vpr_mcap.io.atomic import atomic_output
from vpr_mcap.matching.runtime import DeviceOption, RuntimeOptions, TorchPlugin, resolve_device

WEIGHTS_ENV = "VPR_MCAP_WEIGHTS"
MAGICLEAP_URL = "https://github.com/magicleap/SuperGluePretrainedNetwork/raw/master/models/weights/{}"


@dataclass
class WeightsOptions(DeviceOption):
    """Options of a network with a downloadable official checkpoint (its plugin's Config inherits them),
    and where it runs."""

    weights_dir: str | None = setting(None, local=True)  # None: $VPR_MCAP_WEIGHTS, else ~/.cache/vpr-mcap/weights
    download: bool = setting(True, local=True)  # fetch the checkpoint from its URL when absent
    random_weights: bool = False  # random initialisation: for tests and timing only, never for results


def received_options(options: dict[str, Any]) -> dict[str, Any]:
    """A plugin's options as a file made elsewhere may set them (``--config-from``): without those that describe
    this machine (:class:`WeightsOptions`' local fields), and a ``weights`` file (YOLO's) by its name only, so it
    is looked up in this machine's weights directory, never at the sender's path."""
    local = {f.name for f in dataclasses.fields(WeightsOptions) if f.metadata.get("local")}
    kept = {k: v for k, v in options.items() if k not in local}
    if isinstance(kept.get("weights"), str):
        kept["weights"] = Path(kept["weights"]).name
    return kept


def weights_directory(weights_dir: str | Path | None = None) -> Path:
    """The option, else ``$VPR_MCAP_WEIGHTS``, else ``~/.cache/vpr-mcap/weights``."""
    if weights_dir is not None:
        return Path(weights_dir).expanduser()
    if (from_environment := environment().VPR_MCAP_WEIGHTS) is not None:
        return Path(from_environment).expanduser()
    return Path.home() / ".cache" / "vpr-mcap" / "weights"


def weights_locations(*option_sets: dict) -> list[Path]:
    """The weights folders and files that plugins with these options read: each ``weights_dir`` (or the default
    folder) and each ``weights`` path that exists; an output must never land on or in one of them."""
    found = {weights_directory(None)}
    for options in option_sets:
        if options.get("weights_dir"):
            found.add(weights_directory(options["weights_dir"]))
        if options.get("weights") and Path(str(options["weights"])).exists():
            found.add(Path(str(options["weights"])))
    return sorted(found)


def find_weights(name: str, weights_dir: str | Path | None = None) -> Path | None:
    """``name`` as a path, else in the weights directory; None when neither exists (never downloads)."""
    for candidate in (Path(name), weights_directory(weights_dir) / name):
        if candidate.is_file():
            return candidate
    return None


def fetch_weights(name: str, url: str | None, weights_dir: str | Path | None = None, download: bool = True,
                  hint: str = "") -> Path:
    """Path of weights file ``name`` in the weights directory, downloading it from ``url`` if missing."""
    root = weights_directory(weights_dir)
    path = root / name
    if path.is_file():
        return path
    where = f"put {hint or name} in {root} (or set {WEIGHTS_ENV})" + (f"; source: {url}" if url else "")
    if not download or url is None:
        raise OfflineError(f"weights {name} not found: {where}")
    try:
        with urllib.request.urlopen(url, timeout=30) as response, atomic_output(path, replace=True) as (_, handle):
            handle.write(response.read())
    except OSError as exc:
        raise OfflineError(f"cannot download {name} ({exc.__class__.__name__}): {where}") from None
    return path


def file_fingerprint(path: str | Path) -> str:
    """Name, size and a hash of the first MiB of a file (or the string itself if it is no file).

    Cache keys include it so that swapping a weights file invalidates cached features.
    """
    path = Path(path)
    if not path.is_file():
        return str(path)
    with path.open("rb") as handle:
        head = hashlib.sha1(handle.read(1 << 20)).hexdigest()[:10]
    return f"{path.name}:{path.stat().st_size}:{head}"


def load_official(net: torch.nn.Module, name: str, url: str, options: WeightsOptions) -> str:
    """Load checkpoint ``name`` (fetched from ``url`` if allowed) into ``net``, on ``options.device`` (resolved), in
    eval mode; returns its fingerprint for cache keys (``"random"`` with ``random_weights``)."""
    fingerprint = "random"
    if options.random_weights:
        net.eval()
    else:
        path = fetch_weights(name, url, options.weights_dir, options.download)
        load_checkpoint(net, path)
        fingerprint = file_fingerprint(path)
    net.to(resolve_device(options.device))
    return fingerprint


@dataclass
class OfficialOptions(WeightsOptions, RuntimeOptions):
    """Where an official network's checkpoint comes from, where it runs and in what precision: with the network's
    own options, the ``Config`` of an :class:`OfficialNetwork`."""


class OfficialNetwork(TorchPlugin):
    """Base of a plugin running one of the SuperPoint/SuperGlue authors' networks with their checkpoint: ``self.net``
    is a ``Network`` of ``self.network_config`` (the ``NetworkConfig`` fields of ``Config``) computing in
    ``self.dtype``, with ``WEIGHTS_FILE`` from their repository loaded strictly (``self.weights``: its fingerprint)."""

    thread_safe = True  # a call changes no state (an eval-mode network): threads of one process may share one
    Network: ClassVar[type[torch.nn.Module]]
    NetworkConfig: ClassVar[type[Any]]
    WEIGHTS_FILE: ClassVar[str]

    def __init__(self, **options: Any) -> None:
        super().__init__(**options)
        self.network_config = part_of(self.config, self.NetworkConfig)
        self.net = self.Network(self.network_config, self.dtype)
        self.weights = load_official(self.net, self.WEIGHTS_FILE, MAGICLEAP_URL.format(self.WEIGHTS_FILE), self.config)


def load_checkpoint(module: torch.nn.Module, path: Path) -> torch.nn.Module:
    """Load a state dict with ``strict=True`` and switch to eval mode."""
    state = torch.load(path, map_location="cpu", weights_only=True)
    module.load_state_dict(state, strict=True)
    return module.eval()
