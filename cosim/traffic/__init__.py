"""Traffic: the intruders' (and a sampled own-ship's) behaviour from MIT Lincoln Laboratory's
encounter models, paired into encounters as MIT LL's encounter generation tool pairs them
(docs/traffic.md). No flight here: ``truth/`` flies what this stage samples."""

from ..scenario import ScenarioError


def check_flyable(scenario):
    """Refuse to fly an encounter-model scenario that cannot be flown yet: kinematic truth, or
    a sampled own-ship (``cosim.run.intruder_history.check``; the traffic stage samples them,
    ``cosim encounters`` writes them)."""
    if scenario["geometry"]["kind"] == "uncor":
        if scenario["truth"] != "jsbsim":
            raise ScenarioError(
                f"truth: {scenario['name']} has {scenario['truth']!r} with geometry.kind "
                "'uncor'; allowed: 'jsbsim' (the encounter model's intruder is flown by JSBSim)")
        if scenario["traffic"]["ownship"] != "plan":
            raise ScenarioError(
                f"traffic.ownship: {scenario['name']} has {scenario['traffic']['ownship']!r}; "
                "allowed for a flown run: 'plan' (a sampled own-ship is not flown yet; cosim "
                f"encounters {scenario['name']} --runs N --seed S --out DIR writes its "
                "encounters)")
