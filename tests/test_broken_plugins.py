"""Issue 18 class 9 (plugins): a third-party distribution whose plugins are broken (a module that is not
installed, an attribute that is not there, a constructor that raises) or named like the project's own
(a processor ``submap``, an extractor ``sift``). A broken plugin never stops the others and is named when it
is asked for; a name two distributions register is refused wherever it is used, naming both; ``vpr-mcap
plugins`` lists every registration and what is wrong with it."""

from __future__ import annotations

import hashlib
import json
import textwrap

import pytest

from tests.tiny_drives import drives  # noqa: F401 (fixtures)
from vpr_mcap.cli import main

DIST = "third-party-plugins"
MODULE = '''
class Submap:
    """Claims the name of the project's own submap processor."""
    name = "submap"


class Sift:
    """Claims the name of the project's own SIFT extractor."""
    name = "sift"


class Exploding:
    """A converter whose constructor fails."""
    name = "exploding"

    def __init__(self):
        raise RuntimeError("licence server unreachable")
'''
ENTRY_POINTS = """
[vpr_mcap.converters]
ghost = ghost_module_not_installed:Converter
exploding = third_party_plugins:Exploding

[vpr_mcap.processors]
submap = third_party_plugins:Submap

[vpr_mcap.extractors]
sift = third_party_plugins:Sift
missing = third_party_plugins:NotThere
"""


@pytest.fixture
def installed(tmp_path_factory, monkeypatch):
    """The distribution installed the way pip lays one out (a module and its dist-info) on the path."""
    site = tmp_path_factory.mktemp("site")
    (site / "third_party_plugins").mkdir(parents=True)
    (site / "third_party_plugins" / "__init__.py").write_text(textwrap.dedent(MODULE))
    info = site / "third_party_plugins-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {DIST}\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text(ENTRY_POINTS)
    monkeypatch.syspath_prepend(str(site))
    return site


def stderr_lines(capsys) -> list[str]:
    return capsys.readouterr().err.strip().splitlines()


def test_plugins_lists_every_registration_and_what_is_wrong_with_it(installed, capsys):
    capsys.readouterr()
    assert main(["plugins", "--json"]) == 0
    captured = capsys.readouterr()
    rows = {(r["kind"], r["name"], r["distribution"]): r["options"] for r in json.loads(captured.out)["plugins"]}
    assert "No module named 'ghost_module_not_installed'" in rows[("converter", "ghost", DIST)]
    assert "licence server" not in rows[("converter", "exploding", DIST)]  # it loads; only creating it fails
    assert "has no attribute 'NotThere'" in rows[("extractor", "missing", DIST)]
    for kind, name in (("processor", "submap"), ("extractor", "sift")):
        for dist in (DIST, "vpr-mcap"):
            assert f"{kind} '{name}' is registered by " in rows[(kind, name, dist)]
            assert DIST in rows[(kind, name, dist)] and "vpr-mcap" in rows[(kind, name, dist)]
    assert rows[("matcher", "nn-ratio", "vpr-mcap")].startswith("ratio")  # the good ones list their options
    warnings = captured.err.strip().splitlines()
    assert len(warnings) == 2 and all(w.startswith("warning: ") and DIST in w for w in warnings), warnings
    assert main(["plugins"]) == 0  # the table too


def test_a_broken_converter_does_not_stop_convert_and_is_named_when_asked_for(installed, drives, tmp_path, capsys):
    out = tmp_path / "a.mcap"
    capsys.readouterr()
    assert main(["convert", str(drives.src_a), "-o", str(out), "--sensors", "ins"]) == 0
    err = stderr_lines(capsys)
    assert any("skipped: converter plugin 'ghost' of third-party-plugins" in e for e in err), err
    assert any("skipped: converter plugin 'exploding'" in e and "licence server unreachable" in e for e in err), err
    assert out.stat().st_size > 0
    for name, words in (("ghost", "No module named 'ghost_module_not_installed'"), ("exploding", "cannot be created")):
        target = tmp_path / f"{name}.mcap"
        assert main(["convert", str(drives.src_a), "-o", str(target), "--converter", name]) == 2
        err = stderr_lines(capsys)
        assert len(err) == 1 and err[0].startswith("error: ") and DIST in err[0] and words in err[0], err
        assert not target.exists()


def digests(*paths) -> list[str]:
    return [hashlib.sha256(p.read_bytes()).hexdigest() for p in paths]


@pytest.mark.parametrize("clashing", ["processor submap", "extractor sift"])
def test_a_name_two_distributions_register_is_refused_naming_both(installed, drives, tmp_path, capsys, clashing):
    before = digests(drives.a, drives.b)
    out = tmp_path / "o.vpr.mcap"
    kind, name = clashing.split()
    config = tmp_path.parent / f"{tmp_path.name}.toml"  # for the extractor: a chain without the clashing submap
    config.write_text('processors = ["frames", "detections", "matches", "pair-features"]\n')
    args = drives.annotate_args(drives.a, drives.b, out, "--max-pairs", "2",
                                *(["--config", str(config)] if kind == "extractor" else []))
    capsys.readouterr()
    assert main(args) == 2
    err = stderr_lines(capsys)
    assert len(err) == 1 and err[0].startswith("error: "), err
    assert f"{kind} '{name}' is registered by {DIST} (third_party_plugins:" in err[0] and "and by vpr-mcap (" in err[0]
    assert list(tmp_path.iterdir()) == []
    assert digests(drives.a, drives.b) == before
