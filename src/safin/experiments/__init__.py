"""safin.experiments."""
