"""A cell on disk: its folder name (identity), its files (store: tables, provenance, checkpoints), its
policy read back (checkpoints), its curve's mirrors (loggers), a sweeper's objective. Torch-free but
checkpoints.py (docs/architecture.md, docs/outputs.md)."""
