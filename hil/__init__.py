"""hil: orchestration (channel emulator, scenarios, launcher, metrics, plots, the `hil` command); see
ARCHITECTURE.md."""
