"""What completes and checks a composed config beside its dataclasses (peglab/config.py, at the top):
the building blocks of its checks, the cross-field rules, the presets, the scale's budget. Torch-free,
Hydra-free (docs/architecture.md)."""
