"""Checkpoints of the online controller: JSON with a format version, exact floats, no pickle.

Floats are stored as ``float.hex`` strings, so a controller restored from a checkpoint continues
bit for bit like the uninterrupted one. A checkpoint of another format version, plant size or
controller design is refused with a message that says what differs.
"""

from __future__ import annotations

import json
import math
from os import PathLike
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .exceptions import CheckpointError
from .io import write_json
from .online import FAULT_KINDS, STATE_FORMAT, STATE_VERSION, _State

if TYPE_CHECKING:
    from .mrac import Controller
    from .online import FaultSettings, OnlineController

__all__ = ["save_checkpoint", "load_checkpoint", "restore_state"]


def save_checkpoint(path: str | PathLike[str], controller: "OnlineController") -> Path:
    """Write ``controller.state_dict()`` to ``path`` as JSON, atomically."""
    return write_json(path, controller.state_dict())


def load_checkpoint(path: str | PathLike[str], controller: "Controller",
                    faults: "FaultSettings | None" = None, *, engine: str = "auto") -> "OnlineController":
    """Resume an :class:`~adaptive_ies.online.OnlineController` for ``controller`` from a JSON file.

    ``engine`` is the controller's (see :class:`~adaptive_ies.online.OnlineController`); a
    checkpoint written by one engine resumes in the other.

    Raises
    ------
    CheckpointError
        Unreadable file, another format version, plant size or design.
    """
    from .online import FaultSettings, OnlineController

    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint not found: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CheckpointError(f"{path}: not a readable JSON checkpoint ({exc})") from None
    return OnlineController.from_state_dict(controller, doc, faults or FaultSettings(), engine=engine)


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


def restore_state(ctl: "OnlineController", doc: Any) -> _State:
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
    want = {"n": ctl.n, "m": ctl.m, "q": ctl.q}
    if sizes != want:
        raise CheckpointError(
            f"checkpoint is for a plant with sizes {sizes} (n states, m inputs, q regressors); this controller has "
            f"{want}: restore it into a controller of the same plant"
        )
    if doc.get("basis") != list(ctl.controller.basis.names):
        raise CheckpointError(f"checkpoint basis {doc.get('basis')} differs from the controller's {list(ctl.controller.basis.names)}")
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
    out = _State(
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
        faults=dict(faults),
        steps=steps,
    )
    values = out.x_r + out.theta + (out.r or []) + (out.e or []) + (out.xi or []) + (out.u or []) + (out.x_good or []) + (out.offset or [])
    if not all(math.isfinite(v) for v in values) or (t is not None and not math.isfinite(t)):
        raise CheckpointError("checkpoint state holds non-finite numbers; it is corrupt")
    if (mode == "recover") != (out.offset is not None):
        raise CheckpointError("checkpoint state.offset: present exactly when mode is 'recover'")
    if t is not None and out.r is None:
        raise CheckpointError("checkpoint state.r: missing for a started controller")
    return out
