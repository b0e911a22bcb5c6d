"""What runs write: tables and metrics (``outputs``), Rerun recordings (``recording``)."""
