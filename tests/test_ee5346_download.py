"""EE5346 download: the pinned checksums are the shared copy's, served over real HTTP (loopback) and file://.

The public repositories cannot be reached here, so a local server (or a file:// URL) plays the mirror;
the code under test (urllib, checksums, atomic rename, the CLI) runs unchanged.
"""

from __future__ import annotations

import functools
import json
import shutil
import socket
import threading
from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

import pytest

from shared_data import EE5346
from vpr_mcap.cli import main
from vpr_mcap.importers.ee5346_sources import FILES, SOURCES, ensure_ee5346, source_url
from vpr_mcap.io.download import sha256_of

pytestmark = pytest.mark.skipif(not EE5346.is_dir(), reason="EE5346 data not present")


class _CountingHandler(SimpleHTTPRequestHandler):
    requests: list[str]

    def do_GET(self) -> None:  # http.server's name
        self.requests.append(self.path)
        super().do_GET()

    def log_message(self, *args) -> None:
        pass


@pytest.fixture()
def served(tmp_path):
    """A copy of the shared EE5346 folder behind http://127.0.0.1:<port>/; yields (url, folder, requests)."""
    root = tmp_path / "mirror"
    shutil.copytree(EE5346, root)
    requests: list[str] = []
    handler = functools.partial(type("H", (_CountingHandler,), {"requests": requests}), directory=str(root))
    server = ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}/", root, requests
    finally:
        server.shutdown()
        server.server_close()


def _closed_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def test_pinned_checksums_are_those_of_the_shared_copy():
    on_disk = {str(p.relative_to(EE5346)) for p in EE5346.rglob("*") if p.suffix in (".txt", ".npy")}
    assert set(FILES) == on_disk
    for relative, sha256 in FILES.items():
        assert sha256_of(EE5346 / relative) == sha256, relative


def test_urls_point_at_the_pinned_commits_of_the_three_repositories():
    assert source_url("pairs/robotcar_qAutumn_dbNight_easy_final.txt") == (
        "https://raw.githubusercontent.com/MedlarTea/EE5346_2023_project/"
        "2b6e2a2e81cecd7fd0f3e2005168951eafbd093e/robotcar_qAutumn_dbNight_easy_final.txt")
    assert source_url("published_features/dbNight_easy.npy") == (
        "https://raw.githubusercontent.com/MrZZZZzzzz/EE5346-Visual-Place-Recognition-Project/"
        "31f983b220ec66782421e65bfc86f0e0556d9dc5/report_results/dbNight_easy.npy")
    counts = "external_counts/Aspanformer_RemoveEgo/match_points_cnt_robotcar_qAutumn_dbNight_diff_final.txt"
    assert source_url(counts) == (
        "https://raw.githubusercontent.com/Crayon-new/Loop-Closure-Verification-Based-on-Environmental-Invariance-"
        "Feature-Points/9e01dea0a4941cbe0f82d742892bdd5b7354a84e/output/Aspanformer_RemoveEgo/"
        "match_points_cnt_robotcar_qAutumn_dbNight_diff_final.txt")
    assert FILES[counts] == "3a8307450c35d2f934d6b86e26f29cc7af1509523d0f7be76b6e031a13eeb5ba"  # the shared copy's
    assert set(SOURCES) == {r.split("/")[0] for r in FILES}
    assert source_url("pairs/a.txt", "http://host/x/") == "http://host/x/pairs/a.txt"


def test_download_gives_the_published_bytes_once(served, tmp_path):
    url, _root, requests = served
    folder, downloaded = ensure_ee5346(tmp_path / "cache", mirror=url)
    assert downloaded == len(FILES) == len(requests) == 32  # 6 pair lists, 6 feature files, 5 methods x 4 counts
    for relative in FILES:
        assert (folder / relative).read_bytes() == (EE5346 / relative).read_bytes()
    assert ensure_ee5346(folder, mirror=url) == (folder, 0)  # all verified: nothing fetched again
    assert len(requests) == 32
    (folder / "pairs/robotcar_qAutumn_dbNight_easy_final.txt").write_text("changed\n")  # a damaged cache file
    assert ensure_ee5346(folder, mirror=url)[1] == 1
    assert requests[-1] == "/pairs/robotcar_qAutumn_dbNight_easy_final.txt"


def test_file_urls_work_as_a_mirror(tmp_path):
    folder, downloaded = ensure_ee5346(tmp_path / "cache", mirror=EE5346.resolve().as_uri())
    assert downloaded == 32
    assert sha256_of(folder / "published_features/dbSunCloud_val_final.npy") == FILES[
        "published_features/dbSunCloud_val_final.npy"]


def test_a_changed_file_is_refused_and_not_saved(served, tmp_path, capsys):
    url, root, _ = served
    npy = root / "published_features" / "dbNight_diff.npy"
    data = bytearray(npy.read_bytes())
    data[-1] ^= 1  # one bit of one feature value
    npy.write_bytes(bytes(data))
    out = tmp_path / "cache"
    assert main(["download-ee5346", "-o", str(out), "--mirror", url]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "published_features/dbNight_diff.npy" in err[0] and "sha256" in err[0], err
    assert not (out / "published_features" / "dbNight_diff.npy").exists()
    assert not list(out.rglob("*.partial"))  # no half-written file either


def test_offline_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "cache"
    mirror = f"http://127.0.0.1:{_closed_port()}/"
    assert main(["download-ee5346", "-o", str(out), "--mirror", mirror]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot download" in err[0] and "offline?" in err[0], err
    assert not [p for p in out.rglob("*") if p.is_file()]


def test_http_404_is_an_offline_error(served, tmp_path, capsys):
    url, root, _ = served
    (root / "pairs" / "robotcar_qAutumn_dbNight_easy_final.txt").unlink()
    assert main(["download-ee5346", "-o", str(tmp_path / "c"), "--mirror", url]) == 2
    assert "HTTP 404" in capsys.readouterr().err


@pytest.mark.slow
def test_reproduce_without_a_folder_uses_the_cache(served, tmp_path, monkeypatch):
    url, _, requests = served
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert main(["download-ee5346", "--mirror", url]) == 0
    assert (tmp_path / "xdg" / "vpr-mcap" / "ee5346" / "pairs").is_dir()
    n = len(requests)
    out = tmp_path / "results"
    assert main(["reproduce-ee5346", "-o", str(out)]) == 0  # verified cache: no download (nor network) needed
    assert len(requests) == n
    night = {r["method"]: r for r in json.loads((out / "results.json").read_text())["pair_lists"]["Night-easy"]}
    assert round(100 * night["pp"]["r_at_100p"], 1) == 56.0  # the paper's number, from the cached copy
