"""safin.sim."""
