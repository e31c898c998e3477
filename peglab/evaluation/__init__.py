"""The evaluation protocol (docs/protocol.md): the test rollouts, the failure classes, the audit at
each mark, the return taken apart, the slopes' activity, the confusion counts and what it costs.
Torch-free: costs.py and confusion.py (the aggregator reads them)."""
