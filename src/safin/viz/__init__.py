"""safin.viz."""
