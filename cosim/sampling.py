"""Sampled encounters: scenario keys drawn per run from a distribution.

A scenario's ``[sample]`` table maps a key path to a distribution, e.g.

    [sample]
    "target.maneuvers[0].rate_dps" = {dist = "normal", mean = 10.0, sigma = 5.0}
    "geometry.az0_deg" = {dist = "uniform", low = -30.0, high = 30.0}

Each run draws its values from its own random stream (so the draws do not depend on the batch's
split), puts them into its copy of the scenario, and validates that copy: a draw that leaves the
allowed range (a negative range, say) fails that run with the key named, and the batch goes on.
Only keys that describe one encounter can be sampled (geometry, the aircraft's maneuvers and
noise, the field of view, the initial errors); keys that the runs of a batch share (the grid,
the filter) cannot.
"""

from __future__ import annotations

import copy
import re

from .scenario import SCHEMA, ScenarioError, validate

SAMPLEABLE_PREFIXES = ("geometry.", "uav.", "target.", "sensor.fov_", "tracker.range_error_m",
                       "tracker.speed_error_mps")
DISTRIBUTIONS = {"normal": ("mean", "sigma"), "uniform": ("low", "high")}
_PART = re.compile(r"^([A-Za-z_][\w-]*)((?:\[\d+\])*)$")


def parse_path(key):
    """'target.maneuvers[0].rate_dps' -> ['target', 'maneuvers', 0, 'rate_dps']."""
    out = []
    for part in key.split("."):
        m = _PART.match(part)
        if not m:
            raise ScenarioError(f"sample.{key}: not a key path; allowed: e.g. "
                                "\"target.maneuvers[0].rate_dps\"")
        out.append(m.group(1))
        out.extend(int(i) for i in re.findall(r"\[(\d+)\]", m.group(2)))
    return out


def _get(node, path, key):
    for p in path:
        try:
            node = node[p]
        except (KeyError, IndexError, TypeError):
            raise ScenarioError(f"sample.{key}: the scenario has no such key") from None
    return node


def _set(node, path, value):
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


def check_samples(scenario, samples):
    """Validate the [sample] table against the resolved scenario; returns [(key, path, spec)]."""
    if not isinstance(samples, dict):
        raise ScenarioError("sample: allowed: a table of key = {dist = ..., ...}")
    out = []
    for key, spec in samples.items():
        if not key.startswith(SAMPLEABLE_PREFIXES):
            raise ScenarioError(f"sample.{key}: cannot be sampled per run; allowed: keys under "
                                + ", ".join(SAMPLEABLE_PREFIXES))
        path = parse_path(key)
        value = _get(scenario, path, key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(f"sample.{key}: is {value!r}; allowed: a numeric key")
        if not isinstance(spec, dict) or spec.get("dist") not in DISTRIBUTIONS:
            raise ScenarioError(f"sample.{key}: allowed: {{dist = \"normal\", mean, sigma}} or "
                                "{dist = \"uniform\", low, high}")
        params = DISTRIBUTIONS[spec["dist"]]
        extra = set(spec) - {"dist", *params}
        if extra or any(not isinstance(spec.get(p), int | float) or isinstance(spec.get(p), bool)
                        for p in params):
            raise ScenarioError(f"sample.{key}: a {spec['dist']!r} needs numbers "
                                + ", ".join(params) + (f"; unknown: {', '.join(sorted(extra))}"
                                                       if extra else ""))
        if spec["dist"] == "normal" and spec["sigma"] < 0:
            raise ScenarioError(f"sample.{key}.sigma: got {spec['sigma']}; allowed: >= 0")
        if spec["dist"] == "uniform" and spec["high"] < spec["low"]:
            raise ScenarioError(f"sample.{key}: high < low; allowed: low <= high")
        out.append((key, path, spec))
    return out


def draw(scenario, samples, rng):
    """This run's scenario and the values drawn for it (in the table's key order)."""
    if not samples:
        return scenario, {}
    run = copy.deepcopy(scenario)
    drawn = {}
    for key, path, spec in check_samples(scenario, samples):
        if spec["dist"] == "normal":
            value = float(rng.normal(spec["mean"], spec["sigma"]))
        else:
            value = float(rng.uniform(spec["low"], spec["high"]))
        _set(run, path, value)
        drawn[key] = value
    return validate(run, SCHEMA), drawn
