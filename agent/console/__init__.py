"""The operator console: a page served by the agent that shows what the run is doing (docs/console.md)."""
