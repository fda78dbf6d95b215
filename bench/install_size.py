"""What an install costs: a fresh venv per extras set, then distributions and disk use (one table).

    python -m bench.install_size                                  # base, each extra, all, all+dev
    python -m bench.install_size --pre "torch torchvision --index-url https://download.pytorch.org/whl/cpu"
                                                                  # the CPU path: PyTorch's CPU wheels first
    python -m bench.install_size --source ../old-checkout all     # another tree (e.g. before a change)

Each row is a new virtual environment (``python -m venv``, pip upgraded as ``.ci/run`` does) with
``--pre`` packages installed first (a CPU build of torch, say) and then ``pip install -e "SRC[EXTRAS]"``.
"packages" counts the installed distributions except pip and setuptools; "MiB" is the venv's disk use.
Slow (minutes per row, gigabytes of disk while it runs); every venv is deleted afterwards.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

DEFAULT_SETS = ("base", "lightglue", "yolo", "rerun", "dev", "all", "all,dev")
NOT_COUNTED = {"pip", "setuptools"}
_LIST_DISTRIBUTIONS = ("import importlib.metadata as m, json; "
                       "print(json.dumps(sorted({d.metadata['Name'].lower() for d in m.distributions()})))")


@dataclass
class InstallCost:
    """One extras set in one fresh venv."""

    extras: str
    packages: int
    mib: float
    largest: list[tuple[str, float]]  # (top-level folder in site-packages, MiB), largest first


def _disk_mib(path: Path) -> float:
    """Disk use under ``path`` in MiB (allocated blocks, as ``du``)."""
    out = subprocess.run(["du", "-sk", str(path)], check=True, capture_output=True, text=True).stdout
    return int(out.split()[0]) / 1024


def _largest(site: Path, n: int = 5) -> list[tuple[str, float]]:
    sizes = [(p.name, _disk_mib(p)) for p in site.iterdir() if p.is_dir() and not p.name.endswith(".dist-info")]
    return sorted(sizes, key=lambda s: -s[1])[:n]


def measure(source: Path, extras: str, pre: list[str], workdir: Path) -> InstallCost:
    """Create a venv, install ``pre`` then ``source[extras]`` editable, measure, delete it."""
    venv = workdir / f"venv-{extras.replace(',', '+')}"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "--quiet"]
    try:
        subprocess.run([*pip, "install", "--upgrade", "pip"], check=True)
        if pre:
            subprocess.run([*pip, "install", *pre], check=True)
        spec = str(source) if extras == "base" else f"{source}[{extras}]"
        subprocess.run([*pip, "install", "-e", spec], check=True)
        listed = subprocess.run([str(venv / "bin" / "python"), "-c", _LIST_DISTRIBUTIONS], check=True,
                                capture_output=True, text=True)
        names = set(json.loads(listed.stdout)) - NOT_COUNTED
        site = next((venv / "lib").glob("python*/site-packages"))
        return InstallCost(extras, len(names), _disk_mib(venv), _largest(site))
    finally:
        shutil.rmtree(venv, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("sets", nargs="*", default=list(DEFAULT_SETS), help="extras sets: base, yolo, all,dev, ...")
    parser.add_argument("--source", type=Path, default=Path(__file__).resolve().parent.parent, help="project tree")
    parser.add_argument("--pre", default="", help="pip arguments installed first, e.g. 'torch==2.13.0'")
    parser.add_argument("--workdir", type=Path, default=None, help="where the venvs go (default: a temp dir)")
    args = parser.parse_args()
    pre = shlex.split(args.pre)
    workdir = Path(tempfile.mkdtemp(prefix="vpr-install-", dir=args.workdir))
    rows = []
    try:
        for extras in args.sets:
            rows.append(measure(args.source.resolve(), extras, pre, workdir))
            print(f"measured {extras}", file=sys.stderr, flush=True)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    base = next((r for r in rows if r.extras == "base"), None)
    print(f"pre-installed: {args.pre or '(nothing)'}; source: {args.source}")
    print("| extras | packages | MiB | + vs base | largest folders (MiB) |")
    print("|---|---:|---:|---:|---|")
    for r in rows:
        delta = "" if base is None or r is base else f"+{r.packages - base.packages} / +{r.mib - base.mib:.0f}"
        top = ", ".join(f"{name} {mib:.0f}" for name, mib in r.largest)
        print(f"| `{r.extras}` | {r.packages} | {r.mib:.0f} | {delta} | {top} |")


if __name__ == "__main__":
    main()
