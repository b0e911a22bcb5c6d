"""Encounter co-simulation: scenario, aircraft truth, sensor, engine, logging, batches, CLI."""
