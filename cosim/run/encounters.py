"""The encounters of a ``geometry.kind = "uncor"`` scenario, run by run as a batch draws them,
and ``cosim encounters``' folder of them (docs/traffic.md).

Run i of seed S draws from ``SeedSequence(S, spawn_key=(i,))``, the batch's: its ``[sample]``
keys from the run's "sampling" stream (``engine.simulate``'s draw), then the encounter from its
"traffic" stream, so an encounter written here is the one a batch of the same scenario and
seed flies as run i.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from ..io import outputs
from ..scenario import ScenarioError, to_toml
from ..scenario.sampling import draw
from ..traffic import export, pairing
from ..truth.maneuvers import plan_turn_rates
from . import engine, folders
from .chunks import run_seed


def check_scenario(scenario):
    """The traffic configuration of a scenario that forms encounters from the model, with its
    model read and its nominal vertical-miss shares computed (so that bad input is refused
    before any folder is touched); ScenarioError otherwise."""
    if scenario["geometry"]["kind"] != "uncor":
        raise ScenarioError(f"geometry.kind: got {scenario['geometry']['kind']!r}; allowed for "
                            "cosim encounters: 'uncor' (the intruder from the encounter model, "
                            "e.g. daa-uncor)")
    config = pairing.TrafficConfig.of(scenario)
    model = pairing.model_of(config)
    layers = model.initial.cardinality[model.index("L")]
    if len(config.altitude_layers_ft) != layers + 1:
        raise ScenarioError(f"traffic.altitude_layers_ft: {len(config.altitude_layers_ft)} "
                            f"edges; allowed: {layers + 1} (the model's {layers} layers)")
    for key, label in (("geographic_domain", "G"), ("airspace_class", "A")):
        r = model.initial.cardinality[model.index(label)]
        if getattr(config, key) > r:
            raise ScenarioError(f"traffic.{key}: got {getattr(config, key)}; allowed: 0 (drawn)"
                                f" or a category 1..{r} of the model's {label}")
    pairing.nominal_vmd_bin_shares(config)
    return config


@dataclass
class RunEncounter:
    run: int
    scenario: dict  # the run's scenario (its [sample] draws in)
    drawn: dict
    encounter: pairing.Encounter
    weight: float  # run_facts.weight


def run_encounter(scenario, seed, run) -> RunEncounter:
    rngs = engine.run_streams(run_seed(seed, run))
    sc, drawn = draw(scenario, scenario["sample"], rngs["sampling"])
    config = pairing.TrafficConfig.of(sc)
    turns = plan_turn_rates(sc, config.duration_s) if config.ownship == "plan" else None
    enc = pairing.sample_encounter(config, rngs["traffic"], turns)
    return RunEncounter(run, sc, drawn, enc, engine.run_weight(scenario, sc, drawn, enc))


def write_encounters(out, scenario, runs, seed, progress=None):
    """Draw runs 0..runs-1 and write the folder's files; returns encounters.json's document.
    A run whose encounter cannot be formed is listed with its reason; the others go on."""
    out = Path(out)
    config = check_scenario(scenario)
    tracks = out / "tracks"
    tracks.mkdir(exist_ok=True)
    rows, failed = [], []
    for i in range(runs):
        try:
            r = run_encounter(scenario, seed, i)
        except pairing.EncounterError as exc:
            failed.append({"run": i, "reason": str(exc)})
            continue
        outputs.write_text(tracks / f"run-{i:06d}.csv", export.track_csv(r.encounter))
        rows.append(export.geometry_row(i, r.encounter, r.weight))
        if progress is not None:
            progress(i + 1, runs)
    outputs.write_text(out / "geometry.csv", export.geometry_csv(rows))
    outputs.write_text(out / "scenario.toml", to_toml(scenario))
    doc = {
        "scenario": scenario["name"], "seed": seed, "runs": runs, "runs_ok": len(rows),
        "failed": failed,
        "model_file": Path(config.model_file).name,
        "model_sha256": folders.file_sha256(config.model_file),
        "ownship": config.ownship, "t_cpa_s": config.t_cpa_s,
        "duration_s": config.duration_s,
        "weight_relative_speed": scenario["weight"]["relative_speed"],
        "nominal_vmd_bin_shares": list(pairing.nominal_vmd_bin_shares(config)),
        "vmd_normalizer": pairing.vmd_normalizer(config),
        "files": {"tracks/run-NNNNNN.csv": "per encounter, one row per aircraft and second",
                  "geometry.csv": "per encounter, its geometry and weights",
                  "scenario.toml": "the resolved scenario"},
        "track_columns": export.TRACK_UNITS, "geometry_columns": export.GEOMETRY_UNITS,
    }
    outputs.write_json(out / "encounters.json", json.loads(json.dumps(outputs._clean(doc))))
    return doc
