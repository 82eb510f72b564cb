"""safin.envs."""
