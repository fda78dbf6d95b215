"""Package boundaries: the import names an install holds, what the library imports, how the benchmarks start.

The converters' folder ``converters/`` installs as ``vpr_mcap_converters`` (``pyproject.toml``; why: the
README, "Package names"); the library reaches it only through the plugin registry.
"""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
FOLDERS = {"vpr_mcap": "vpr_mcap", "vpr_mcap_converters": "converters"}  # import name -> folder of the tree
CONVERTER_NAMES = ("converters", "vpr_mcap_converters")  # the old import name and the new one
TARGET = re.compile(r"^(?:vpr_mcap_)?converters\.[\w.]+:\w+$")  # a "module:attribute" string naming one


def _packages_in_tree() -> set[str]:
    found = set()
    for name, folder in FOLDERS.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            found.add(".".join((name, *init.parent.relative_to(ROOT / folder).parts)))
    return found


def test_every_package_folder_installs_under_its_import_name():
    setuptools = PYPROJECT["tool"]["setuptools"]
    assert setuptools["package-dir"] == {"vpr_mcap_converters": "converters"}
    assert sorted(setuptools["packages"]) == sorted(_packages_in_tree())


def test_the_converters_that_run_are_this_trees_folder():
    import vpr_mcap_converters

    where = Path(vpr_mcap_converters.__file__).resolve().parent
    assert where == (ROOT / "converters").resolve(), (
        f"vpr_mcap_converters is imported from {where}, not this tree's converters/: PYTHONPATH does not supply it "
        "(its folder has another name); install this tree (pip install -e .)")


def test_library_code_reaches_the_converters_only_through_the_registry():
    offenders = []
    for path in sorted((ROOT / "vpr_mcap").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and TARGET.match(node.value):
                names = [node.value]  # e.g. an option group's CONFIG = "module:Class"
            else:
                continue
            offenders += [f"{path.relative_to(ROOT)}:{node.lineno} {name}" for name in names
                          if name.split(".")[0] in CONVERTER_NAMES]
    assert offenders == []


def test_the_synthetic_street_is_a_synthesizer_plugin_that_writes_the_folder_it_announces(tmp_path):
    from vpr_mcap import registry
    from vpr_mcap.io.synthesizers import Synthesizer, synthesizer, synthetic_config

    plugin = registry.plugins("synthesizer")["synthetic"]
    assert plugin.distribution == "vpr-mcap" and plugin.target.startswith("vpr_mcap_converters.synthetic.")
    street = synthesizer()
    assert isinstance(street, Synthesizer)
    config = synthetic_config(frames=2, image_size=(16, 12), seed=3, margin_m=2.0)
    target = street.target(tmp_path, config)
    assert not target.exists()
    assert street.write(tmp_path, config) == target
    assert len(list((target / "stereo" / "centre").glob("*.png"))) == 2
    with pytest.raises(ValueError, match="unknown synthesizer 'lunar'; installed: synthetic"):
        synthesizer("lunar")


def test_the_demo_refuses_what_the_synthetic_street_refuses_naming_its_own_key():
    from vpr_mcap.config import ConfigError
    from vpr_mcap.demo import DemoConfig

    assert DemoConfig(day_seed=100_000).day_seed == 100_000  # the street's own limit
    with pytest.raises(ConfigError, match=r"^night_seed: must be at most 100000, not 100001$"):
        DemoConfig(night_seed=100_001)
    with pytest.raises(ConfigError, match=r"^image_size: must be even and >= 8 pixels, not 321x240$"):
        DemoConfig(image_size=(321, 240))


@pytest.mark.slow
def test_every_benchmark_is_a_module_of_the_bench_package_that_leaves_sys_path_alone():
    names = sorted(p.stem for p in (ROOT / "bench").glob("*.py") if p.stem != "__init__")
    # -P: not the current directory; PYTHONPATH: this tree, as `python -m bench.x` from its root has it
    probe = ("import importlib, sys\n"
             "before = list(sys.path)\n"
             f"modules = [importlib.import_module('bench.' + n) for n in {names!r}]\n"
             "assert sys.path == before, [p for p in sys.path if p not in before]\n"
             "print(sorted(m.__name__ for m in modules if hasattr(m, 'main')))\n")
    done = subprocess.run([sys.executable, "-P", "-c", probe], cwd=ROOT, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    scripts = ast.literal_eval(done.stdout.strip().splitlines()[-1])
    assert scripts == [f"bench.{n}" for n in names if n != "timing"]  # every one but the shared helpers


@pytest.mark.slow  # 3 s: a child process importing torch
def test_a_benchmark_that_imports_a_sibling_starts_with_help_as_a_module():
    done = subprocess.run([sys.executable, "-P", "-m", "bench.integrity", "--help"], cwd=ROOT, capture_output=True,
                          text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith("usage: ") and "--rendered" in done.stdout
