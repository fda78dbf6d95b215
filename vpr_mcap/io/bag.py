"""A drive as ROS writes it: one ``.mcap`` file, or a rosbag2 folder (``metadata.yaml`` and one or several MCAP
files, split by size or duration). Every command that reads a drive resolves its argument here, once: the files
it reads, in order. A bag this project cannot read (SQLite ``.db3`` storage, a ROS 1 ``.bag``, a bag compressed
file by file) is refused with the one command that converts it.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import yaml

from vpr_mcap.errors import InputError
from vpr_mcap.io.inputs import read_file, require_regular_file
from vpr_mcap.io.integrity import check_file

METADATA = "metadata.yaml"
METADATA_MAX_BYTES = 16 * 1024 * 1024  # a rosbag2 metadata.yaml lists topics and files: a few KB to a few MB
CONVERT = "rosbags-convert --src {src} --dst {dst} --dst-storage mcap"  # rosbags' command, installed with vpr-mcap


@dataclass(frozen=True)
class LogFiles:
    """The MCAP files of one drive, in recording order; ``bag`` is the rosbag2 folder they came from (None for a
    single file given as such), ``message_compression`` rosbag2's per-message compression (``zstd``) or ""."""

    files: tuple[Path, ...]
    bag: Path | None = None
    message_compression: str = ""

    @property
    def path(self) -> Path:
        """What the user named: the folder of a bag, else the file."""
        return self.bag if self.bag is not None else self.files[0]

    @property
    def name(self) -> str:
        """The drive's name for people: the bag folder's name, or the file's without ``.mcap``."""
        return self.path.name.removesuffix(".mcap")

    @property
    def content_id(self) -> str:
        """Names the drive's content, not its path (a copy or move keeps it): the one file's content id
        (:func:`~vpr_mcap.io.integrity.check_file`), or a hash of its files' in order."""
        ids = [check_file(f).content_id for f in self.files]
        return ids[0] if len(ids) == 1 else hashlib.sha256(json.dumps(ids).encode()).hexdigest()

    @property
    def size(self) -> int:
        return sum(check_file(f).size for f in self.files)


def _converted(path: Path, why: str) -> InputError:
    dst = path.with_name(path.name.removesuffix(path.suffix) + "_mcap")
    return InputError(path, f"{why}: convert it first with `{CONVERT.format(src=path, dst=dst)}`")


def _read_metadata(folder: Path) -> dict:
    path = folder / METADATA
    text = read_file(path, "rosbag2 metadata file", METADATA_MAX_BYTES)  # bounded, and an input no output replaces
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(path, f"not valid YAML: {str(exc).splitlines()[0]}") from None
    except RecursionError:  # PyYAML composes nested collections recursively
        raise InputError(path, "not valid YAML here: nested too deeply") from None
    info = data.get("rosbag2_bagfile_information") if isinstance(data, dict) else None
    if not isinstance(info, dict):
        raise InputError(path, "not a rosbag2 metadata file (no rosbag2_bagfile_information table)")
    return info


def _bag_files(folder: Path) -> LogFiles:
    info = _read_metadata(folder)
    storage = str(info.get("storage_identifier", ""))
    if storage == "sqlite3":
        raise _converted(folder, "a rosbag2 bag in SQLite (.db3) storage")
    if storage != "mcap":
        raise InputError(folder / METADATA, f"storage {storage!r}: vpr-mcap reads MCAP bags")
    mode = str(info.get("compression_mode", "") or "").lower()
    compression = str(info.get("compression_format", "") or "")
    if mode == "file" and compression:
        raise _converted(folder, f"a bag compressed file by file ({compression})")
    names = info.get("relative_file_paths")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise InputError(folder / METADATA, "relative_file_paths lists no files")
    files = []
    for name in names:
        file = folder / name
        if Path(name).is_absolute() or ".." in Path(name).parts:
            raise InputError(folder / METADATA, f"file {name!r} lies outside the bag folder")
        require_regular_file(file, "MCAP file")
        files.append(file)
    return LogFiles(tuple(files), folder, compression if mode == "message" else "")


def log_files(path: str | Path) -> LogFiles:
    """The files of the drive at ``path``: an ``.mcap`` file, or a rosbag2 folder (its ``metadata.yaml`` says
    which files, in order). An :class:`InputError` names what cannot be read and how to convert it."""
    path = Path(path)
    if path.is_dir():
        if (path / METADATA).exists():
            return _bag_files(path)
        if any(path.glob("*.db3")):
            raise _converted(path, "a rosbag2 bag in SQLite (.db3) storage without metadata.yaml")
        raise InputError(path, f"a folder without {METADATA}: give an .mcap file or a rosbag2 bag folder")
    suffix = path.suffix.lower()
    if suffix == ".db3":
        raise _converted(path.parent, "a rosbag2 SQLite (.db3) file")
    if suffix == ".bag":
        raise _converted(path, "a ROS 1 bag")
    if suffix == ".yaml" and path.name == METADATA:
        return _bag_files(path.parent)
    require_regular_file(path, "MCAP file")
    return LogFiles((path,))
