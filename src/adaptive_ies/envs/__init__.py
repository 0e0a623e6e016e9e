"""Gymnasium environments of the package's plants (``pip install "adaptive-ies[gym]"``).

``adaptive_ies/GHX-v0`` (:class:`GHXEnv`) is registered when this package is imported:
``import adaptive_ies.envs`` then ``gymnasium.make("adaptive_ies/GHX-v0")`` or
``gymnasium.make_vec("adaptive_ies/GHX-v0", num_envs=8)``; or, without the import,
``gymnasium.make("adaptive_ies.envs:adaptive_ies/GHX-v0")`` (Gymnasium imports the module first).
:class:`ScenarioEnv` (``ScenarioEnv.from_scenario(path)``, registered as ``adaptive_ies/Scenario-v0`` with
``scenario=path``) is the generic form for any scenario.
"""

from __future__ import annotations

try:
    import gymnasium
except ImportError as exc:  # pragma: no cover - the extra is missing
    raise ImportError('adaptive_ies.envs needs gymnasium: pip install "adaptive-ies[gym]"') from exc

from .plant_env import TRAVEL_WEIGHT, GHXEnv, ScenarioEnv, denormalise_action, normalise_action, scenario_env

__all__ = ["GHXEnv", "ScenarioEnv", "TRAVEL_WEIGHT", "ENV_ID", "SCENARIO_ENV_ID", "denormalise_action",
           "normalise_action", "register_envs", "scenario_env"]

#: The registered id of :class:`GHXEnv`.
ENV_ID = "adaptive_ies/GHX-v0"
#: The registered id of the generic form (``scenario=`` a scenario file).
SCENARIO_ENV_ID = "adaptive_ies/Scenario-v0"


def register_envs() -> None:
    """Register ``adaptive_ies/GHX-v0`` and ``adaptive_ies/Scenario-v0`` with Gymnasium (idempotent)."""
    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="adaptive_ies.envs.plant_env:GHXEnv")
    if SCENARIO_ENV_ID not in gymnasium.registry:
        gymnasium.register(id=SCENARIO_ENV_ID, entry_point="adaptive_ies.envs.plant_env:scenario_env")


register_envs()
