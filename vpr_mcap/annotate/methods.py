"""The methods of a run: ``matching.matcher`` may name several, comma-separated (``--matcher sift,orb``); a
configuration and a stage per method, and which method a model scores. How a run of several methods is laid
out in lanes of processors is :mod:`vpr_mcap.annotate.lanes`."""

from __future__ import annotations

import dataclasses

from vpr_mcap.matching import FrameCache, FrameMatchingStage, MatchingConfig
from vpr_mcap.verifier import Verifier


def _repeated(names: list[str]) -> list[str]:
    """The names that stand more than once in ``names``, sorted."""
    return sorted({n for n in names if names.count(n) > 1})


def matcher_names(matching: MatchingConfig) -> list[str]:
    """The methods ``matching.matcher`` names (comma-separated, in order); a ``ValueError`` naming the option
    for an empty name or one given twice."""
    names = [n.strip() for n in matching.matcher.split(",")]
    if any(not n for n in names):
        raise ValueError(f"matcher: an empty name in {matching.matcher!r}")
    twice = _repeated(names)
    if twice:
        raise ValueError(f"matcher: {', '.join(twice)} given more than once")
    return names


def method_configs(matching: MatchingConfig) -> list[MatchingConfig]:
    """One matching configuration per method named (``matching`` itself for one)."""
    names = matcher_names(matching)
    return [matching] if len(names) == 1 else [dataclasses.replace(matching, matcher=n) for n in names]


def method_stages(matching: MatchingConfig, cache: FrameCache) -> list[FrameMatchingStage]:
    """A stage per method, all on one frame cache (each method's entries under its own key); a ``ValueError``
    for an unknown name, bad options, or two names that are one method (``auto`` and what it chose)."""
    stages = [FrameMatchingStage(m, cache) for m in method_configs(matching)]
    chosen = [s.method.name for s in stages]
    twice = _repeated(chosen)
    if twice:
        raise ValueError(f"matcher: {', '.join(twice)} given more than once ({matching.matcher!r})")
    return stages


def lane_models(model: Verifier | None, methods: list[str]) -> list[Verifier | None]:
    """The model that scores each method's pairs: ``model`` for the method it was trained on (the method or one
    of its ``+icp`` variants: ``sift+icp`` scores ``sift``, not ``sif`` or ``sift2``), None for the others; a
    ``ValueError`` when it is for none of them, before any work (each pair would be refused otherwise)."""
    if model is None:
        return [None] * len(methods)
    own = [model if model.method == m or model.method.startswith(m + "+") else None for m in methods]
    if not any(own):
        raise ValueError(f"model is for method {model.method!r}, this run's matcher is {','.join(methods)!r}")
    return own
