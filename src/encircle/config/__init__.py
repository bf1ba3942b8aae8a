"""Validated scenario configuration (pydantic models loaded from YAML)."""

from encircle.config.scenario import Scenario, ScenarioError, load_scenario, resolve_scenario_path

__all__ = ["Scenario", "ScenarioError", "load_scenario", "resolve_scenario_path"]
