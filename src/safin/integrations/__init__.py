"""safin.integrations."""
