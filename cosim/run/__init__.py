"""Running encounters: one end to end (``engine``), many seeded (``batch``)."""
