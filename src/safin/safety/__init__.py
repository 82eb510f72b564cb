"""safin.safety."""
