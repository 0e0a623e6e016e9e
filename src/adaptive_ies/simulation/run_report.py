"""What a finished run's JSON says about it: diverged or supervised, and what it asked of the actuators.

One definition for ``simulate``, ``replay`` and the study, so their JSON files carry the same keys:

- :func:`run_status`: ``diverged``, ``divergence_time`` [s] (null unless diverged), ``cause`` (plain
  words, empty unless diverged), ``supervised`` (the online supervisor took over at least once; only
  known when the run's ``extra`` has a ``"supervisor"`` entry) and, then, that entry itself;
- :func:`actuator_block`: the per-input metrics of
  :mod:`~adaptive_ies.simulation.actuator_metrics` (``travel``, ``time_at_limit``, ``peak_rate``,
  ``hf_share``, ``u_min``, ``u_max``) with the limits they were measured against;
- :func:`feasibility_block`: the share of the samples whose exact-tracking input lies within the
  limits, and that input's range per input (:mod:`~adaptive_ies.control.feasibility`);
- :func:`state_envelope` and :func:`first_exit`: the divergence criterion of the sampled-data paths
  (see :data:`ENVELOPE_SPANS`).

:data:`DIVERGED_EXIT_STATUS` is the command line's exit status for a run that diverged.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..control.feasibility import feasibility
from ..models.actuators import Actuators
from ..models.data import ReferenceTrajectory
from ..models.plant import Plant
from .actuator_metrics import actuator_metrics

__all__ = [
    "DIVERGED_EXIT_STATUS",
    "ENVELOPE_FLOOR",
    "ENVELOPE_SPANS",
    "actuator_block",
    "diverged_line",
    "feasibility_block",
    "first_exit",
    "json_safe",
    "run_status",
    "state_envelope",
]

#: Exit status of ``simulate`` and ``replay`` when the closed loop diverged (0: success, 2: an error).
DIVERGED_EXIT_STATUS = 3

#: Half-width of the sampled paths' state envelope beyond the reference's range, in spans of that
#: range per state. ``replay`` gives the online controller the same envelope as its plausibility
#: bounds, so a plant state outside it makes every measurement an ``out_of_range`` fault: the
#: controller holds or falls back from then on and the loop is open. That is when the run diverged.
ENVELOPE_SPANS = 5.0
#: Smallest span of a state's reference, as a share of ``1 + max |x_ref|`` (see :func:`state_envelope`).
ENVELOPE_FLOOR = 0.1


def _num(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


def json_safe(v: Any) -> Any:
    """A JSON-ready copy of ``v``: arrays become lists, non-finite floats None (JSON has no NaN)."""
    if isinstance(v, dict):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [json_safe(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return _num(v)
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, np.integer):
        return int(v)
    return v


def run_status(diverged: bool, divergence_time: float = float("nan"), cause: str = "",
               extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """The status keys of a run's JSON.

    Parameters
    ----------
    diverged : bool
        Whether the loop diverged.
    divergence_time : float
        When it was detected [s] (NaN when it did not diverge).
    cause : str
        Why, in plain words.
    extra : dict, optional
        The run's ``extra``; a ``"supervisor"`` entry (the online supervisor's record: a mapping with
        ``"events"``, or the list of events) makes the run ``supervised`` when it holds any event.

    Returns
    -------
    dict
        ``diverged``, ``divergence_time`` [s] or None, ``cause``, ``supervised`` and, when the run
        had a supervisor, ``supervisor`` (its record, as given).
    """
    doc: dict[str, Any] = {
        "diverged": bool(diverged),
        "divergence_time": _num(divergence_time) if diverged else None,
        "cause": str(cause) if diverged else "",
        "supervised": False,
    }
    if extra and "supervisor" in extra:
        sup = extra["supervisor"]
        events = sup.get("events", ()) if isinstance(sup, dict) else sup
        doc["supervised"] = bool(events is not None and len(events) > 0)
        doc["supervisor"] = sup
    return doc


def diverged_line(command: str, status: dict[str, Any], hint: str) -> str:
    """The one line a command prints on stderr for a diverged run: when, why and what to try."""
    t = status.get("divergence_time")
    when = f" at t = {t:.6g} s" if t is not None else ""
    cause = str(status.get("cause", "")).rstrip(".")
    return f"adaptive-ies {command}: the closed loop diverged{when}: {cause}. Try: {hint}"


def state_envelope(x_ref: Any, spans: float = ENVELOPE_SPANS,
                   floor: float = ENVELOPE_FLOOR) -> tuple[np.ndarray, np.ndarray]:
    """The state envelope: the reference's range per state widened by ``spans`` of its span on each side.

    Parameters
    ----------
    x_ref : array_like, shape (N, n)
        State reference [state units].
    spans : float
        Widening, in spans of each state's reference.
    floor : float
        The span counts as at least ``floor * (1 + max |x_ref|)`` per state, so a short or flat
        reference does not give a needle-thin envelope.

    Returns
    -------
    lower, upper : ndarray, shape (n,)
    """
    x_ref = np.asarray(x_ref, float)
    lo, hi = x_ref.min(axis=0), x_ref.max(axis=0)
    span = np.maximum(hi - lo, floor * (1.0 + np.abs(x_ref).max(axis=0)))
    return lo - spans * span, hi + spans * span


def first_exit(x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> tuple[int, str] | None:
    """Whether the state ``x`` (n,) is non-finite or outside ``[lower, upper]``: ``(state index, why)`` or None."""
    x = np.asarray(x, float)
    for j in range(x.size):
        if not np.isfinite(x[j]):
            return j, f"state {j} became non-finite"
        if x[j] < lower[j] or x[j] > upper[j]:
            return j, f"state {j} reached {x[j]:.4g}, outside its envelope [{lower[j]:.4g}, {upper[j]:.4g}]"
    return None


def actuator_block(t: Any, u: Any, actuators: Actuators, limits_from: str,
                   names: tuple[str, ...] | None = None) -> dict[str, Any]:
    """Per-input actuator metrics of the applied inputs ``u`` at the samples ``t``, with their limits.

    Parameters
    ----------
    t : array_like, shape (N,)
        Uniform sample times [s].
    u : array_like, shape (N, m)
        Applied inputs.
    actuators : Actuators
        The limits ``time_at_limit`` counts against (at or beyond a limit).
    limits_from : str
        Where the limits come from (e.g. ``"[actuators]"``, ``"ghx_actuators()"``), written with them.
    names : tuple of str, optional
        Input names.

    Returns
    -------
    dict
        ``{"limits_from", "inputs": {name: {"lower", "upper", "travel", "time_at_limit", "peak_rate",
        "hf_share", "u_min", "u_max"}}}`` (an infinite limit is null).
    """
    met = actuator_metrics(t, u, actuators, names=names)
    inputs = met.to_dict()
    for i, name in enumerate(met.names):
        inputs[name] = {"lower": _num(actuators.lower[i]), "upper": _num(actuators.upper[i]), **inputs[name]}
    return {"limits_from": limits_from, "f_cut_hz": met.f_cut, "inputs": inputs}


def feasibility_block(plant: Plant, reference: ReferenceTrajectory, actuators: Actuators) -> dict[str, Any]:
    """``feasible_fraction`` and the exact-tracking input's range per input, for ``plant`` on ``reference``.

    Returns
    -------
    dict
        ``feasible_fraction`` (share of the samples whose exact-tracking input lies within every
        limit), ``exact`` (the reference is reachable at all) and per input ``u_star_min``,
        ``u_star_max`` and ``fraction_out``.
    """
    rep = feasibility(plant, reference, actuators, w=reference.w)
    d = rep.to_dict()
    keep = ("u_star_min", "u_star_max", "fraction_out")
    return {"feasible_fraction": d["feasible_fraction"], "exact": d["exact"],
            "inputs": {name: {k: v[k] for k in keep} for name, v in d["inputs"].items()}}
