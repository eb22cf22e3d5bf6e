"""Experiments over the simulated world: the paper's reproduction (`owmm demo`, `owmm experiment`)."""
