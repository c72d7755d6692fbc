"""The result of one Monte-Carlo draw: the contract between the draw (:mod:`pkmcal.montecarlo.draw`) and
the engine that runs, stores and summarises draws (:mod:`pkmcal.montecarlo.engine`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field


@dataclass(frozen=True)
class DrawResult:
    """What one draw gave.

    Attributes
    ----------
    index : int
        The draw's number ``k`` (its random numbers come from ``SeedSequence(seed, spawn_key=(k,))``,
        wherever it runs).
    tcp_rms_mm, tcp_max_mm : mapping of str to float
        Per strategy that succeeded: RMS and maximum TCP error (mm) over the evaluation region and tools,
        on the drawn robot after that strategy's compensation.
    failures : mapping of str to str
        Per strategy that failed (did not converge, a target out of reach, ...): the reason. A strategy is in
        exactly one of ``tcp_rms_mm`` and ``failures``.
    samples : mapping of str to float
        What was drawn, per tolerance group and effect (e.g. the RMS of the group's drawn deviations, in the
        group's display unit): the inputs of the sensitivity analysis.
    """

    index: int
    tcp_rms_mm: Mapping[str, float] = field(default_factory=dict)
    tcp_max_mm: Mapping[str, float] = field(default_factory=dict)
    failures: Mapping[str, str] = field(default_factory=dict)
    samples: Mapping[str, float] = field(default_factory=dict)
