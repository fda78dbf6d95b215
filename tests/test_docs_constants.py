"""A constant the docs quote as ``NAME = value`` is defined in the code with that value: channels.md went on
quoting ``SUM_EULER_SENTINEL_DEG = 540`` after the code wrote NaN instead (learn.md said so, channels.md not)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
QUOTED = re.compile(r"`([A-Z][A-Z0-9_]{3,}) = ([^`]+)`")


def _defined() -> dict[str, list[tuple[Path, ast.expr]]]:
    """Every module-level ``NAME = ...`` of the project's code, by name."""
    out: dict[str, list[tuple[Path, ast.expr]]] = {}
    for path in [*ROOT.joinpath("vpr_mcap").rglob("*.py"), *ROOT.joinpath("converters").rglob("*.py")]:
        for node in ast.parse(path.read_text()).body:
            targets = node.targets if isinstance(node, ast.Assign) else [node.target] \
                if isinstance(node, ast.AnnAssign) and node.value is not None else []
            for target in targets:
                if isinstance(target, ast.Name) and node.value is not None:
                    out.setdefault(target.id, []).append((path, node.value))
    return out


def _value(node: ast.expr):
    """A literal, or the literal argument of a call such as ``np.array([...])``."""
    if isinstance(node, ast.Call) and len(node.args) == 1:
        node = node.args[0]
    return ast.literal_eval(node)


def test_every_constant_the_docs_quote_has_that_value_in_the_code():
    defined = _defined()
    quoted = [(md, name, text) for md in [*ROOT.joinpath("docs").glob("*.md"), ROOT / "README.md"]
              for name, text in QUOTED.findall(md.read_text())]
    assert quoted, "the pattern finds no quoted constant: the test checks nothing"
    for md, name, text in quoted:
        assert name in defined, f"{md.name} quotes `{name} = {text}`, which the code does not define"
        values = [np.asarray(_value(node), dtype=float) for _, node in defined[name]]
        doc = np.asarray(ast.literal_eval(text), dtype=float)
        assert any(v.shape == doc.shape and np.allclose(v, doc, rtol=0, atol=0) for v in values), \
            (md.name, name, text, [str(p.relative_to(ROOT)) for p, _ in defined[name]])
