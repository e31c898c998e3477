"""peglab: reproduce and extend "Example When Local Optimal Policies Contain Unstable Control" (Song, Slotine,
Pham): PPO, C-PPO, the PI baseline and the stability audit on a batched peg-touching task."""

__version__ = "0.1.0"
