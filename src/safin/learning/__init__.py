"""safin.learning."""
