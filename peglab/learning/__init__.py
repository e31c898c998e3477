"""What learns: the networks (nets, activations, replicate groups), the actor and critic, the PPO update
and the frozen-weights scope (docs/architecture.md)."""
