"""Traffic: the intruders' (and a sampled own-ship's) behaviour from MIT Lincoln Laboratory's
encounter models, paired into encounters as MIT LL's encounter generation tool pairs them
(docs/traffic.md). No flight here: ``truth/`` flies what this stage samples."""

from ..scenario import ScenarioError


def check_flyable(scenario):
    """Refuse to fly an encounter-model scenario: its histories have no flight yet (the
    traffic stage samples them; ``cosim encounters`` writes them)."""
    if scenario["geometry"]["kind"] == "uncor":
        raise ScenarioError(
            f"geometry.kind: {scenario['name']} has 'uncor': the uncorrelated encounter model's "
            "intruder is not flyable yet; allowed: cosim encounters "
            f"{scenario['name']} --runs N --seed S --out DIR (its sampled encounters)")
