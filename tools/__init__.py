"""Developer tools that are not part of the agent (the console screenshots, a DevTools client)."""
