"""The online controller's dynamic state as Python values, and its checks when restored.

This is what a checkpoint holds (see :mod:`adaptive_ies.online.checkpoint`): the controller
packs it into the kernel's flat state vector and reads it back exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..exceptions import CheckpointError

__all__ = ["FAULT_KINDS", "STATE_FORMAT", "STATE_VERSION", "MODES", "ControllerState", "restore_state"]

#: Kinds of measurement fault, as counted in :attr:`OnlineController.faults`.
FAULT_KINDS = ("missing", "nonfinite", "stale", "out_of_range")
#: Identifies a serialised controller state (see :mod:`adaptive_ies.online.checkpoint`).
STATE_FORMAT = "adaptive-ies/online-controller"
STATE_VERSION = 1

@dataclass
class ControllerState:
    """The dynamic state as Python values: what a checkpoint holds (see :mod:`adaptive_ies.online.checkpoint`)."""

    t: float | None = None
    x_r: list[float] = field(default_factory=list)
    theta: list[float] = field(default_factory=list)  # row-major m x q
    r: list[float] | None = None  # r at the last call
    e: list[float] | None = None  # tracking error at the last call, None after a fault
    xi: list[float] | None = None  # regressor at the last call
    u: list[float] | None = None  # last applied input
    x_good: list[float] | None = None  # last good measurement
    t_meas: float = -math.inf  # timestamp of the last accepted measurement
    mode: str = "ok"  # "ok", "fault" or "recover"
    offset: list[float] | None = None  # recover: applied input minus the adaptive command, decaying to 0
    w: list[float] | None = None  # measured exogenous inputs at the last call (models with E only)
    e_d: list[float] | None = None  # augmented error's e_D (laws with the augmented error only)
    k_d: list[float] | None = None  # and its gain K_D, row-major m x m
    # the added laws' blocks by name, as each declares them (its ``online`` blocks, adaptive_ies.laws)
    laws: dict[str, list[float]] = field(default_factory=dict)
    faults: dict[str, int] = field(default_factory=lambda: {k: 0 for k in FAULT_KINDS})
    steps: int = 0


MODES = ("ok", "fault", "recover")


def _floats(where: str, value: Any, size: int | None = None, *, optional: bool = False) -> list[float] | None:
    if value is None and optional:
        return None
    if not isinstance(value, list) or (size is not None and len(value) != size):
        want = f"a list of {size} hex floats" if size is not None else "a list of hex floats"
        raise CheckpointError(f"checkpoint {where}: expected {want}, got {str(value)[:80]}")
    try:
        return [float.fromhex(v) for v in value]
    except (TypeError, ValueError):
        raise CheckpointError(f"checkpoint {where}: entries must be hex floats (float.hex), got {str(value)[:80]}") from None


def _float(where: str, value: Any) -> float:
    try:
        return float.fromhex(value)
    except (TypeError, ValueError):
        raise CheckpointError(f"checkpoint {where}: expected a hex float, got {value!r}") from None


def restore_state(ctl: Any, doc: Any) -> ControllerState:
    """Check ``doc`` against ``ctl`` and return the dynamic state it holds."""
    if not isinstance(doc, dict) or doc.get("format") != STATE_FORMAT:
        raise CheckpointError(f"not an online-controller checkpoint (expected format {STATE_FORMAT!r})")
    version = doc.get("version")
    if version != STATE_VERSION:
        raise CheckpointError(
            f"checkpoint format version {version!r} is not supported (this adaptive-ies reads version "
            f"{STATE_VERSION}); save it again with a matching adaptive-ies"
        )
    sizes = doc.get("sizes")
    want = {"n": ctl.n, "m": ctl.m, "q": ctl.q, **ctl._law_sizes()}
    if sizes != want:
        raise CheckpointError(
            f"checkpoint is for a plant with sizes {sizes} (n states, m inputs, q regressors; the added laws' "
            f"entries, as each declares them); this controller has {want}: restore it into a controller of the same "
            "plant and law"
        )
    if doc.get("basis") != list(ctl.controller.basis.names):
        raise CheckpointError(f"checkpoint basis {doc.get('basis')} differs from the controller's {list(ctl.controller.basis.names)}")
    labels = doc.get("theta_labels")
    if labels is not None and labels != list(ctl.controller.labels):
        raise CheckpointError(f"checkpoint gains {str(labels)[:120]} differ from the controller's "
                              f"{str(list(ctl.controller.labels))[:120]}: restore it into the same controller")
    design = doc.get("design")
    if not isinstance(design, dict):
        raise CheckpointError("checkpoint design: missing")
    mine = {"G": np.asarray(ctl.controller.G).reshape(-1).tolist(), "A_m": ctl._A_m.reshape(-1).tolist(),
            "mask": list(ctl._mask)}
    for key, value in mine.items():
        if _floats(f"design.{key}", design.get(key), len(value)) != value:
            raise CheckpointError(
                f"checkpoint was made for another controller design ({key} differs); restore it into the same design"
            )
    if _float("design.sigma", design.get("sigma")) != ctl._sigma:
        raise CheckpointError("checkpoint was made for another controller design (sigma differs)")
    st = doc.get("state")
    if not isinstance(st, dict):
        raise CheckpointError("checkpoint state: missing")
    n, m, q = ctl.n, ctl.m, ctl.q
    faults = st.get("faults")
    if not isinstance(faults, dict) or set(faults) != set(FAULT_KINDS) or not all(
            isinstance(v, int) and v >= 0 for v in faults.values()):
        raise CheckpointError(f"checkpoint state.faults: expected counts for {', '.join(FAULT_KINDS)}")
    mode = st.get("mode")
    if mode not in ("ok", "fault", "recover"):
        raise CheckpointError(f"checkpoint state.mode: expected ok, fault or recover, got {mode!r}")
    steps = st.get("steps")
    if not isinstance(steps, int) or steps < 0:
        raise CheckpointError(f"checkpoint state.steps: expected a count, got {steps!r}")
    t = None if st.get("t") is None else _float("state.t", st.get("t"))
    out = ControllerState(
        t=t,
        x_r=_floats("state.x_r", st.get("x_r"), n) if t is not None else [],
        theta=_floats("state.theta", st.get("theta"), m * q),
        r=_floats("state.r", st.get("r"), m, optional=True),
        e=_floats("state.e", st.get("e"), n, optional=True),
        xi=_floats("state.xi", st.get("xi"), q, optional=True),
        u=_floats("state.u", st.get("u"), m, optional=True),
        x_good=_floats("state.x_good", st.get("x_good"), n, optional=True),
        t_meas=_float("state.t_meas", st.get("t_meas")),
        mode=mode,
        offset=_floats("state.offset", st.get("offset"), m, optional=True),
        w=_floats("state.w", st.get("w"), getattr(ctl, "k", 0), optional=True),
        e_d=_floats("state.e_d", st.get("e_d"), n, optional=True),
        k_d=_floats("state.k_d", st.get("k_d"), m * m, optional=True),
        laws={name: _floats(f"state.{name}", st.get(name), size, optional=True) for name, size in ctl._law_blocks.items()},
        faults=dict(faults),
        steps=steps,
    )
    values = out.x_r + out.theta + (out.r or []) + (out.e or []) + (out.xi or []) + (out.u or []) + (out.x_good or []) + (out.offset or []) + (out.w or []) + (out.e_d or []) + (out.k_d or []) + [v for b in out.laws.values() for v in (b or [])]
    if not all(math.isfinite(v) for v in values) or (t is not None and not math.isfinite(t)):
        raise CheckpointError("checkpoint state holds non-finite numbers; it is corrupt")
    if (mode == "recover") != (out.offset is not None):
        raise CheckpointError("checkpoint state.offset: present exactly when mode is 'recover'")
    if t is not None and out.r is None:
        raise CheckpointError("checkpoint state.r: missing for a started controller")
    for name, values in out.laws.items():
        if values is None:
            raise CheckpointError(f"checkpoint state.{name}: missing for a controller with this law")
    return out
