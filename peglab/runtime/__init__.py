"""How a cell runs on this machine, whatever it trains: its device, torch threads, torch.compile and the
speed-ups' switches, log lines, progress and graceful stops (docs/architecture.md). The config's parsing
of each stays torch-free."""
