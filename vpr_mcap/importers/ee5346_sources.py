"""Where the EE5346 pair lists, published features and per-pair counts come from; a verified copy in the cache.

The pair lists are the course repository's (MedlarTea/EE5346_2023_project), the features the paper's
(``report_results/*.npy`` of MrZZZZzzzz/EE5346-Visual-Place-Recognition-Project), and the per-pair match
counts of another EE5346 project (``output/<method>/match_points_cnt_*.txt`` of
Crayon-new/Loop-Closure-Verification-Based-on-Environmental-Invariance-Feature-Points: SIFT, ORB,
ASpanFormer, ASpanFormer with the ego vehicle's matches removed, and also outside a background mask).
All are pinned to a commit, and every file to its SHA-256, so the folder :func:`ensure_ee5346` returns
holds exactly the bytes the published numbers were computed from, laid out as
:func:`vpr_mcap.importers.ee5346.import_ee5346` reads them (``pairs/``, ``published_features/``,
``external_counts/``).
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
COUNTS_REPOSITORY = "Crayon-new/Loop-Closure-Verification-Based-on-Environmental-Invariance-Feature-Points"
COUNTS_COMMIT = "9e01dea0a4941cbe0f82d742892bdd5b7354a84e"
# per-pair score sources in the folder: source name (the prefix of its methods) -> folder
SCORE_SOURCES = {"crayon": "external_counts"}
# local folder -> URL prefix of its files
SOURCES = {
    "pairs": f"https://raw.githubusercontent.com/{PAIRS_REPOSITORY}/{PAIRS_COMMIT}/",
    "published_features": f"https://raw.githubusercontent.com/{FEATURES_REPOSITORY}/{FEATURES_COMMIT}/report_results/",
    "external_counts": f"https://raw.githubusercontent.com/{COUNTS_REPOSITORY}/{COUNTS_COMMIT}/output/",
}
# path in the folder -> SHA-256 (of the files at the commits above)
FILES = {
    "pairs/robotcar_qAutumn_dbNight_easy_final.txt": "495cd3e3124ab5c35498f5e1afb29640c10bf16bd6e78d38217c32795c2d4ed1",
    "pairs/robotcar_qAutumn_dbNight_diff_final.txt": "9bb671a11958f3a61822a7fc28bfeb98f1346c76ffd9d0498e7f88d1a12f4567",
    "pairs/robotcar_qAutumn_dbNight_val_final.txt": "dc86cc622bc02e0ca360fd6954f16e44b5de1dc5b2a52ae5e39477c1d7327aad",
    "pairs/robotcar_qAutumn_dbSunCloud_easy_final.txt":
        "a905d863ddd90771556f8ba81b5c3995fa780e2123835285600c81283b09a73c",
    "pairs/robotcar_qAutumn_dbSunCloud_diff_final.txt":
        "b13bf25d9632400eb69e623e9874d7470ce2f6010637b644fd1f80503efa0d4f",
    "pairs/robotcar_qAutumn_dbSunCloud_val_final.txt":
        "285bd3b0d453f9354b34b0153bbf20a14423fe6a929f45e2b4e650c050e3184b",
    "published_features/dbNight_easy.npy": "bdc3b57e475e0792fd0e7f50f62688ee9655c21fc142876b66b93dd860c49b01",
    "published_features/dbNight_diff.npy": "c6d183b44ce625e660153f911fbcbec7ae183a56ce6a2c251ef8a83fbcdfa7a0",
    "published_features/dbNight_val_final.npy": "e5165e37d8ce9a40c7195800dae4d0a622553ebdb92c6fd3e8efb6153e521cdd",
    "published_features/dbSunCloud_easy.npy": "44410d93d5e4b19485d5928a2244f9f1adf2047789afeef0c6ea3645803dcfc6",
    "published_features/dbSunCloud_diff.npy": "49527804704dcb6daf6e619c1826683917cf7eec7c3e4076e9dc0c12cc2e02b5",
    "published_features/dbSunCloud_val_final.npy": "10c9b7dfcecb9b36dd146056c66bf5081954cec425babfb76b7fadcac81bfe57",
    "external_counts/Aspanformer/match_points_cnt_robotcar_qAutumn_dbNight_diff_final.txt":
        "f0875170f35aaea205c9b15ac5b60fd43a5e65b6f5f48e1e2b20870f7220987c",
    "external_counts/Aspanformer/match_points_cnt_robotcar_qAutumn_dbNight_easy_final.txt":
        "b782e7f90c9537100656002548739d3ed3d7e4acdc02952e8244e2efbf58b789",
    "external_counts/Aspanformer/match_points_cnt_robotcar_qAutumn_dbSunCloud_diff_final.txt":
        "aa6da569debbdae934b3df0dfa94ea08cd01e3e79af557e25c7391526cd3298b",
    "external_counts/Aspanformer/match_points_cnt_robotcar_qAutumn_dbSunCloud_easy_final.txt":
        "2fc2c335ff9495c6f601626c5a7041906edf139ab822fd2c7db933eb0d8dd7e8",
    "external_counts/Aspanformer_RemoveEgo/match_points_cnt_robotcar_qAutumn_dbNight_diff_final.txt":
        "3a8307450c35d2f934d6b86e26f29cc7af1509523d0f7be76b6e031a13eeb5ba",
    "external_counts/Aspanformer_RemoveEgo/match_points_cnt_robotcar_qAutumn_dbNight_easy_final.txt":
        "0b32404a3f9eba66938f0fd1acda3f269b866c2199e527526eda2577c1295087",
    "external_counts/Aspanformer_RemoveEgo/match_points_cnt_robotcar_qAutumn_dbSunCloud_diff_final.txt":
        "88d2e5a80c2cc0876148a8c29730e14450f6323cd84b0c2842accafcc7c14b4e",
    "external_counts/Aspanformer_RemoveEgo/match_points_cnt_robotcar_qAutumn_dbSunCloud_easy_final.txt":
        "0618676cd3223a1847f6362cd0bd9bd8cea010b50e5e4e097868c6000d77211f",
    "external_counts/Aspanformer_RemoveEgo_BgMask/match_points_cnt_robotcar_qAutumn_dbNight_diff_final.txt":
        "811e2d65d01282ae86df175e19734ff07146877bdd6ba8121f339365ade6af4d",
    "external_counts/Aspanformer_RemoveEgo_BgMask/match_points_cnt_robotcar_qAutumn_dbNight_easy_final.txt":
        "1df84b8cef31bee2686f3ac33f025fa90d14919d232045cbe4765248d81483b4",
    "external_counts/Aspanformer_RemoveEgo_BgMask/match_points_cnt_robotcar_qAutumn_dbSunCloud_diff_final.txt":
        "6f3ebfdf9d1be853f6e02c2928291e409679ae89d55f7a8fef5694700f2f81b5",
    "external_counts/Aspanformer_RemoveEgo_BgMask/match_points_cnt_robotcar_qAutumn_dbSunCloud_easy_final.txt":
        "ae36cb76571c190c6f099689674be298f87c92baf7e29ca3ec7c875226a7c617",
    "external_counts/ORB/match_points_cnt_robotcar_qAutumn_dbNight_diff_final.txt":
        "c682035dcde711e636e66cadd1421d2a5c8a202c016c5c3cf1260bca30c93081",
    "external_counts/ORB/match_points_cnt_robotcar_qAutumn_dbNight_easy_final.txt":
        "5b6fa0da971bcb2f6f94a7bfea4a7f4dc2ebeb0715dc8d4d21f245292b13b580",
    "external_counts/ORB/match_points_cnt_robotcar_qAutumn_dbSunCloud_diff_final.txt":
        "91ec2da73f567de7c926e9a8a26513ecf61163481a6ba0530dbbf8c49d187928",
    "external_counts/ORB/match_points_cnt_robotcar_qAutumn_dbSunCloud_easy_final.txt":
        "2034b99ea9630650cef1e656643f80e4c8afb7d1e13cedd82eb7ffc7623fb57e",
    "external_counts/SIFT/match_points_cnt_robotcar_qAutumn_dbNight_diff_final.txt":
        "d1c8ef0ea0d3dc8b6625f4f041244a4837d306416695c364a6594e3faabd0fc5",
    "external_counts/SIFT/match_points_cnt_robotcar_qAutumn_dbNight_easy_final.txt":
        "f449f4d067b2c2d9f496546e8f1643b71c9fdb8e1d36d615528fe78c5b130220",
    "external_counts/SIFT/match_points_cnt_robotcar_qAutumn_dbSunCloud_diff_final.txt":
        "499c5301f2674b8e7fa7a9d8d95c08e7cd5ec35494dc08712b0aeb0dd46866d5",
    "external_counts/SIFT/match_points_cnt_robotcar_qAutumn_dbSunCloud_easy_final.txt":
        "1bb3a3ff014613caa39b9cabe35cced3996f63c858bac1ac7f317d5c90614067",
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
                raise OfflineError(f"{exc}; offline? copy pairs/, published_features/ and external_counts/ into "
                                   f"{folder} by hand, or download from a mirror") from None
            downloaded += 1
        if progress:
            progress(relative, fetch)
    return folder, downloaded
