"""Domain randomization: parameter spaces, the randomizing env wrapper, ADR, the extension."""
