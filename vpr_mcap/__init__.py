"""vpr-mcap: visual place recognition verification on robot drive logs stored as MCAP.

The public API (docs/api.md): :class:`Frame`, :class:`Verifier`, :class:`Verdict`, :class:`VerifyConfig`, and the
errors it raises, :class:`InputError` and its subclass :class:`FrameError`. They load on first use, so that
``import vpr_mcap`` (and every command) stays light.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from vpr_mcap.version import __version__

if TYPE_CHECKING:
    from vpr_mcap.api import Frame, Verdict, Verifier, VerifyConfig
    from vpr_mcap.errors import FrameError, InputError

_PUBLIC = {"Frame": "vpr_mcap.api", "Verdict": "vpr_mcap.api", "Verifier": "vpr_mcap.api",
           "VerifyConfig": "vpr_mcap.api", "FrameError": "vpr_mcap.errors", "InputError": "vpr_mcap.errors"}

__all__ = ["Frame", "FrameError", "InputError", "Verdict", "Verifier", "VerifyConfig", "__version__"]


def __getattr__(name: str) -> Any:
    """The public names, imported when first asked for (PEP 562)."""
    if name in _PUBLIC:
        return getattr(importlib.import_module(_PUBLIC[name]), name)
    raise AttributeError(f"module 'vpr_mcap' has no attribute {name!r}")
