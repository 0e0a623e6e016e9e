"""An online controller's step timed inside a compiled loop, without the plant (issue 22's compute target).

A Python-called :meth:`~adaptive_ies.online.controller.OnlineController.step` costs the argument
checks, numba's dispatch and the returned copy on top of the law; the compiled sampled loop
(:mod:`adaptive_ies.online.sampled_kernel`) pays none of them, but its time per sample also holds
the plant's integration. :func:`compiled_step_seconds` measures the law's own share: it replays a
recorded run's measurements through the same compiled step
(:data:`~adaptive_ies.online.kernel.step_packed`) in one compiled loop, on a copy of the
controller's buffers (the controller is left as it was), and divides the loop's wall time by the
samples. The replay feeds the recorded states and applied inputs, so the law takes the branches it
took in the closed loop; the supervisor, a separate check, is not replayed, so where it took the
loop over in the run the replayed law goes on adapting (its dearer branch).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .._lazy import njit
from ..exceptions import ValidationError
from .kernel import step_packed

__all__ = ["compiled_step_seconds"]


@njit(cache=True)
def _replay(B, J, ua_at, t, x, x_ref, u_ref, u_applied):
    """``step_packed`` at every sample, the applied input of the interval before written where the
    controller's ``u_applied`` lives (``B[ua_at:]``). Returns the OR of the calls' codes."""
    code = 0
    m = u_applied.shape[1]
    for k in range(t.size):
        if k > 0:
            B[ua_at:ua_at + m] = u_applied[k - 1]
        code |= step_packed(B, J, t[k], x[k], True, x_ref[k], u_ref[k], t[k], False, k > 0)
    return code


def compiled_step_seconds(controller: Any, t: Any, x: Any, x_ref: Any, u_ref: Any, u_applied: Any,
                          repeats: int = 2, samples: int | None = None) -> float:
    """Wall time per sample [s] of ``controller``'s compiled step over a recorded run.

    Parameters
    ----------
    controller : OnlineController
        A controller that has not stepped yet (a fresh one: its buffers are copied, not changed),
        whose basis the kernel evaluates.
    t : array_like (N,)
        Sample times [s].
    x, x_ref : array_like (N, n)
        Measured states and the state reference at the samples [state units].
    u_ref : array_like (N, m)
        Input reference at the samples [input units].
    u_applied : array_like (N, m)
        The input applied from each sample to the next (after the actuators) [input units].
    repeats : int
        Timed replays, each from the fresh buffers, after one untimed replay of two samples (which
        loads the compiled loop); the least of their times per sample is returned (the one least
        disturbed by other work on the machine).
    samples : int, optional
        Replay the run's first ``samples`` samples only (all if omitted).

    Returns
    -------
    float
        Seconds per sample.

    Raises
    ------
    ValidationError
        A controller whose basis is evaluated in Python, arrays of the wrong shapes, or a step that
        refused its input.
    """
    if getattr(controller, "_basis", None) is not None:
        raise ValidationError("compiled_step_seconds: the controller's basis is evaluated in Python (no compiled step)")
    t = np.ascontiguousarray(t, dtype=float)
    x, x_ref, u_ref, ua = (np.ascontiguousarray(a, dtype=float) for a in (x, x_ref, u_ref, u_applied))
    n, m = controller.n, controller.m
    if x.shape != (t.size, n) or x_ref.shape != (t.size, n) or u_ref.shape != (t.size, m) or ua.shape != (t.size, m):
        raise ValidationError(f"compiled_step_seconds: give t (N,), x and x_ref (N, {n}), u_ref and u_applied (N, {m}); "
                              f"got {t.shape}, {x.shape}, {x_ref.shape}, {u_ref.shape}, {ua.shape}")
    if samples is not None:
        t, x, x_ref, u_ref, ua = (a[:max(int(samples), 1)] for a in (t, x, x_ref, u_ref, ua))
    B0, J = controller._B, controller._J
    ua_at = (controller._ua.__array_interface__["data"][0] - B0.__array_interface__["data"][0]) // B0.itemsize
    _replay(B0.copy(), J, ua_at, t[:2], x[:2], x_ref[:2], u_ref[:2], ua[:2])  # load or compile the loop
    times = []
    for _ in range(max(int(repeats), 1)):
        B = B0.copy()
        started = time.perf_counter()
        code = _replay(B, J, ua_at, t, x, x_ref, u_ref, ua)
        times.append((time.perf_counter() - started) / max(t.size, 1))
        if code:
            raise ValidationError(f"compiled_step_seconds: the step refused its input (code {code})")
    return float(min(times))
