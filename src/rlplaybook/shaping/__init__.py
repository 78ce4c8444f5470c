"""Potential-based reward shaping: `mdp` (exact, on tabular MDPs), `potentials` (Phi
functions), `extension` (the `shaping` config section that wraps any agent)."""
