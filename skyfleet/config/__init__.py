"""Scenario configuration: the schema (`schema`: one frozen dataclass per subsystem, composed
into `Scenario`, each value checked at construction) and its TOML front end (`loader`: the
shipped scenario and sweep files, ``extends``, ``--set`` overrides). Every name of both is
importable from here.
"""

from skyfleet.config.loader import (
    apply_overrides,
    load_scenario,
    load_sweep,
    parse_override,
    scenario_from_dict,
    scenario_overrides,
    scenario_to_toml,
    shipped_scenarios,
    sweep_names,
)
from skyfleet.config.schema import (
    MATMUL_PRECISIONS,
    SECTIONS,
    TOP_KEYS,
    AdversaryConfig,
    BrainConfig,
    CommsConfig,
    FlightConfig,
    RewardConfig,
    Scenario,
    ScenarioError,
    SimConfig,
    TaskConfig,
    TrustConfig,
    field_docs,
    replace,
)

__all__ = [
    "MATMUL_PRECISIONS",
    "SECTIONS",
    "TOP_KEYS",
    "AdversaryConfig",
    "BrainConfig",
    "CommsConfig",
    "FlightConfig",
    "RewardConfig",
    "Scenario",
    "ScenarioError",
    "SimConfig",
    "TaskConfig",
    "TrustConfig",
    "apply_overrides",
    "field_docs",
    "load_scenario",
    "load_sweep",
    "parse_override",
    "replace",
    "scenario_from_dict",
    "scenario_overrides",
    "scenario_to_toml",
    "shipped_scenarios",
    "sweep_names",
]
