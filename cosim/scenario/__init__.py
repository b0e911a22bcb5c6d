"""Scenarios: the schema and its defaults (``schema``), per-run sampled keys (``sampling``),
and the built-in TOML files (``builtin/``)."""

from .schema import (
    DEFAULTS,
    SCHEMA,
    ScenarioError,
    builtin_descriptions,
    builtin_names,
    did_you_mean,
    parse_override,
    resolve,
    resolve_table,
    to_toml,
)

__all__ = ["DEFAULTS", "SCHEMA", "ScenarioError", "builtin_descriptions",
           "builtin_names", "did_you_mean", "parse_override", "resolve",
           "resolve_table", "to_toml"]
