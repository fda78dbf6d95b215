"""Where the EE5346 pair lists and published features come from, and a verified copy in the user cache.

The pair lists are the course repository's (MedlarTea/EE5346_2023_project), the features the paper's
(``report_results/*.npy`` of MrZZZZzzzz/EE5346-Visual-Place-Recognition-Project). Both are pinned to a
commit, and every file to its SHA-256, so the folder :func:`ensure_ee5346` returns holds exactly the
bytes the published numbers were computed from, laid out as :func:`converters.ee5346.import_ee5346`
reads them (``pairs/``, ``published_features/``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from vpr_mcap.errors import OfflineError
from vpr_mcap.io.download import download_verified, is_verified, user_cache_dir

PAIRS_REPOSITORY = "MedlarTea/EE5346_2023_project"
PAIRS_COMMIT = "2b6e2a2e81cecd7fd0f3e2005168951eafbd093e"
FEATURES_REPOSITORY = "MrZZZZzzzz/EE5346-Visual-Place-Recognition-Project"
FEATURES_COMMIT = "31f983b220ec66782421e65bfc86f0e0556d9dc5"
# local folder -> URL prefix of its files
SOURCES = {
    "pairs": f"https://raw.githubusercontent.com/{PAIRS_REPOSITORY}/{PAIRS_COMMIT}/",
    "published_features": f"https://raw.githubusercontent.com/{FEATURES_REPOSITORY}/{FEATURES_COMMIT}/report_results/",
}
# path in the folder -> SHA-256 (of the files at the commits above)
FILES = {
    "pairs/robotcar_qAutumn_dbNight_easy_final.txt": "495cd3e3124ab5c35498f5e1afb29640c10bf16bd6e78d38217c32795c2d4ed1",
    "pairs/robotcar_qAutumn_dbNight_diff_final.txt": "9bb671a11958f3a61822a7fc28bfeb98f1346c76ffd9d0498e7f88d1a12f4567",
    "pairs/robotcar_qAutumn_dbNight_val_final.txt": "dc86cc622bc02e0ca360fd6954f16e44b5de1dc5b2a52ae5e39477c1d7327aad",
    "pairs/robotcar_qAutumn_dbSunCloud_easy_final.txt": "a905d863ddd90771556f8ba81b5c3995fa780e2123835285600c81283b09a73c",
    "pairs/robotcar_qAutumn_dbSunCloud_diff_final.txt": "b13bf25d9632400eb69e623e9874d7470ce2f6010637b644fd1f80503efa0d4f",
    "pairs/robotcar_qAutumn_dbSunCloud_val_final.txt": "285bd3b0d453f9354b34b0153bbf20a14423fe6a929f45e2b4e650c050e3184b",
    "published_features/dbNight_easy.npy": "bdc3b57e475e0792fd0e7f50f62688ee9655c21fc142876b66b93dd860c49b01",
    "published_features/dbNight_diff.npy": "c6d183b44ce625e660153f911fbcbec7ae183a56ce6a2c251ef8a83fbcdfa7a0",
    "published_features/dbNight_val_final.npy": "e5165e37d8ce9a40c7195800dae4d0a622553ebdb92c6fd3e8efb6153e521cdd",
    "published_features/dbSunCloud_easy.npy": "44410d93d5e4b19485d5928a2244f9f1adf2047789afeef0c6ea3645803dcfc6",
    "published_features/dbSunCloud_diff.npy": "49527804704dcb6daf6e619c1826683917cf7eec7c3e4076e9dc0c12cc2e02b5",
    "published_features/dbSunCloud_val_final.npy": "10c9b7dfcecb9b36dd146056c66bf5081954cec425babfb76b7fadcac81bfe57",
}

# progress(relative path, downloaded): called once per file
Progress = Callable[[str, bool], None]


def default_ee5346_dir() -> Path:
    """``~/.cache/vpr-mcap/ee5346`` (``$XDG_CACHE_HOME`` respected)."""
    return user_cache_dir("ee5346")


def source_url(relative: str, mirror: str | None = None) -> str:
    """The URL of one file: under ``mirror`` (a base URL laid out like the folder), else its repository."""
    if mirror:
        return f"{mirror.rstrip('/')}/{relative}"
    folder, name = relative.split("/", 1)
    return SOURCES[folder] + name


def local_mirror(mirror: str | None) -> Path | None:
    """The folder a ``file://`` mirror names (an input the download must not write into), else None."""
    if not mirror or not mirror.startswith("file:"):
        return None
    from urllib.parse import unquote, urlparse

    return Path(unquote(urlparse(mirror).path))


def ensure_ee5346(folder: str | Path | None = None, mirror: str | None = None,
                  progress: Progress | None = None) -> tuple[Path, int]:
    """Make ``folder`` (default :func:`default_ee5346_dir`) hold every file verified; returns it and how
    many files were downloaded (those missing or with other bytes; the rest are not fetched again)."""
    folder = Path(folder) if folder is not None else default_ee5346_dir()
    downloaded = 0
    for relative, sha256 in FILES.items():
        target = folder / relative
        fetch = not is_verified(target, sha256)
        if fetch:
            try:
                download_verified(source_url(relative, mirror), target, sha256)
            except OfflineError as exc:
                raise OfflineError(f"{exc}; offline? copy pairs/ and published_features/ into {folder} "
                                   f"by hand, or download from a mirror") from None
            downloaded += 1
        if progress:
            progress(relative, fetch)
    return folder, downloaded
