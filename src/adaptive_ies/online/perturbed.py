"""The compiled sampled loop's inputs for a batch of perturbed plants, built as arrays.

The online counterpart of :mod:`adaptive_ies.simulation.perturbed`: the packed controller buffers
(:func:`perturbed_online`) and the plant arrays (:func:`perturbed_plant_arrays`) that
:func:`adaptive_ies.online.sampled_kernel.run_arrays` takes, equal bit for bit to those that one
:class:`~adaptive_ies.online.controller.OnlineController` and one
:class:`~adaptive_ies.models.plant.Plant` per run give (``tests/test_perturbed.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..control.lqr import LQRTracker
from ..exceptions import ValidationError
from ..simulation.perturbed import Design, PerturbedPlants, prototypes
from .controller import FaultSettings, OnlineController
from .sampled import PlantStepper
from .sampled_kernel import _at, plant_arrays
from .supervisor import supervisor_slots

__all__ = ["perturbed_online", "perturbed_plant_arrays"]


def perturbed_online(plants: PerturbedPlants, designs: Sequence[Design], tracker: LQRTracker,
                     faults: Any = None) -> dict[str, np.ndarray]:
    """The compiled sampled loop's packed controllers of every plant under every design, as
    :func:`~adaptive_ies.online.sampled_kernel.run_arrays` takes them (run order as
    :func:`~adaptive_ies.simulation.perturbed.perturbed_loop`).

    One :class:`~adaptive_ies.online.controller.OnlineController` per design gives the buffers;
    each run's copy differs from it only in ``Theta`` (its state's ``theta`` block and, without
    modifications, the supervisor's nominal gains), which is written in.

    Returns
    -------
    dict
        ``B``, ``J`` (runs, ...) the float and int buffers, ``at``, ``io``, ``theta_nom``,
        ``adapted`` (as :func:`~adaptive_ies.online.sampled_kernel.run_compiled` stacks them).
    """
    b, C = plants.batch, len(designs)
    protos = prototypes(plants, designs, tracker)
    onl = [OnlineController(c, FaultSettings() if faults is None else faults) for c, _ in protos]
    width, iwidth = max(o._B.size for o in onl), max(o._J.size for o in onl)
    mq = max(o.m * o.q for o in onl)
    runs = b * C
    B, J = np.zeros((b, C, width)), np.zeros((C, iwidth), dtype=np.int64)
    theta_nom, adapted = np.zeros((b, C, mq)), np.zeros((C, mq), dtype=bool)
    for c, (o, (proto, theta0)) in enumerate(zip(onl, protos)):
        B[:, c, :o._B.size] = o._B
        at, size = o._off["theta"], o.m * o.q
        B[:, c, at:at + size] = theta0.reshape(b, size)
        J[c, :o._J.size] = o._J
        # the supervisor's nominal gains: the projection centre with modifications, else Theta(0)
        theta_nom[:, c, :size] = (o._theta_nominal if proto.mods is not None else theta0.reshape(b, size))
        adapted[c, :size] = o._adapted
    return {"B": B.reshape(runs, width), "J": np.tile(J, (b, 1)),
            "at": np.tile(np.stack([supervisor_slots(o) for o in onl]), (b, 1)),
            "io": np.tile(np.array([[_at(o._w, o._B), _at(o._ua, o._B)] for o in onl], dtype=np.int64), (b, 1)),
            "theta_nom": theta_nom.reshape(runs, mq), "adapted": np.tile(adapted, (b, 1)),
            "m_q": np.tile(np.array([[o.m, o.q] for o in onl], dtype=np.int64), (b, 1))}


def perturbed_plant_arrays(plants: PerturbedPlants, designs: int) -> dict[str, Any]:
    """The plants of the runs (each plant ``designs`` times in a row) as
    :func:`adaptive_ies.online.sampled_kernel.run_arrays` takes them, with the tolerances and
    layout of a :class:`~adaptive_ies.online.sampled.PlantStepper` (one, over the first plant, gives them)."""
    stepper = PlantStepper([plants.plant(0)])
    if stepper._python:
        raise ValidationError("perturbed batches: the plant basis is evaluated in Python; build the runs one by one")
    one = plant_arrays(stepper)
    runs = plants.batch * designs
    per_draw = lambda arr: np.ascontiguousarray(np.repeat(arr, designs, axis=0), dtype=float)  # noqa: E731
    return {**one, "A": per_draw(plants.A), "B": per_draw(plants.B), "E": per_draw(plants.E), "D": per_draw(plants.D),
            "BrTh": np.repeat(one["BrTh"], runs, axis=0), "F": np.repeat(one["F"], runs, axis=0)}
